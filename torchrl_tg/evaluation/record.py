"""Videos of a trained policy: ``torchrl-tg-record <run> [--noise training|none|adversary]``.

The run's policy acts deterministically (its mean action, as in the evaluation) in its training env
rendered to ``rgb_array`` frames, under the training noise (``training``), no noise (``none``), or
the noise drawn by the run's own trained adversary (``adversary``, TG runs only). Frames go through
TorchRL's :class:`~torchrl.record.VideoRecorder` transform to :class:`VideoFileWriter`, which writes
``<run>/videos/<tag>.mp4`` (``imageio`` with ``imageio-ffmpeg``: the ``video`` extra) or ``.gif``
(Pillow) when no mp4 writer is installed.

Headless machines: MuJoCo renders offscreen through EGL or OSMesa, chosen by ``MUJOCO_GL`` before
MuJoCo is imported; the command sets ``MUJOCO_GL=egl`` unless it is already set. EGL needs a GPU
driver or Mesa's ``libegl1`` (+ ``libgl1-mesa-dri``), OSMesa ``libosmesa6`` (``MUJOCO_GL=osmesa``,
slower). Classic-control envs (CartPole) render through ``pygame`` (``pip install pygame``).

    torchrl-tg-record outputs/<date>/<run>                        # training noise, 1 episode
    torchrl-tg-record outputs/<date>/<run> --noise adversary      # the run's adversary perturbs
    python -m torchrl_tg.evaluation.record <run> --noise none --episodes 3 --max-steps 500
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch

__all__ = ["NOISES", "VideoFileWriter", "main", "record"]

NOISES = ("training", "none", "adversary")
Noise = Literal["training", "none", "adversary"]


class VideoFileWriter:
    """The ``logger`` of a :class:`~torchrl.record.VideoRecorder`: writes each dumped video to a file.

    ``log_video(name, video)`` takes TorchRL's video tensor (``[1, T, C, H, W]`` or ``[T, C, H, W]``,
    ``uint8``) and writes ``<folder>/<name>.<video_format>``: ``mp4`` through imageio's ffmpeg
    plugin, ``gif`` through Pillow. :attr:`written` lists the files.

    Args:
        folder: where the files go (created).

    Keyword Args:
        video_format: ``"mp4"``, ``"gif"`` or ``None`` (mp4 if ``imageio-ffmpeg`` is installed, else gif).
        fps: frames per second.

    Examples:
        >>> import tempfile, torch
        >>> w = VideoFileWriter(tempfile.mkdtemp(), video_format="gif", fps=10)
        >>> w.log_video("demo", torch.zeros(1, 4, 3, 8, 8, dtype=torch.uint8))
        >>> w.written[0].name
        'demo.gif'
    """

    def __init__(self, folder: str | os.PathLike, *, video_format: str | None = None, fps: int = 30) -> None:
        if video_format is None:
            video_format = "mp4" if importlib.util.find_spec("imageio_ffmpeg") is not None else "gif"
        if video_format not in ("mp4", "gif"):
            raise ValueError(f"video_format must be 'mp4' or 'gif', got {video_format!r}.")
        if video_format == "mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
            raise ValueError("video_format='mp4' needs imageio-ffmpeg (pip install -e \".[video]\"); "
                             "or use video_format='gif'.")
        self.folder = Path(folder)
        self.video_format = video_format
        self.fps = int(fps)
        self.written: list[Path] = []

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs: Any) -> None:  # noqa: ARG002
        frames = video.squeeze(0) if video.ndim == 5 else video  # [T, C, H, W]
        frames = frames.permute(0, 2, 3, 1).contiguous().numpy()  # [T, H, W, C]
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{name}.{self.video_format}"
        if self.video_format == "mp4":
            import imageio.v2 as imageio

            imageio.mimwrite(path, list(frames), fps=self.fps, macro_block_size=1)
        else:
            from PIL import Image

            images = [Image.fromarray(f) for f in frames]
            images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / self.fps), loop=0)
        self.written.append(path)


def record(
    run: str | os.PathLike,
    *,
    noise: Noise = "training",
    episodes: int = 1,
    max_steps: int = 1000,
    seed: int = 0,
    selection: str = "final",
    video_format: str | None = None,
    fps: int = 30,
    size: int | None = None,
    out: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Plays ``episodes`` deterministic episodes of ``run``'s policy and records them as one video.

    Args:
        run: a run folder (or a checkpoint file).

    Keyword Args:
        noise: ``"training"`` (the run's own velocity noise), ``"none"``, or ``"adversary"`` (the
            run's trained adversary draws the noise; runs trained with ``adversary=tg``).
        episodes: episodes, one after the other in the video.
        max_steps: the most steps of one episode.
        seed: seeds the env, its noise and the adversary's draws.
        selection: which checkpoint (as ``torchrl-tg-evaluate``: ``final``, ...).
        video_format, fps: as :class:`VideoFileWriter`.
        size: frame width and height in pixels (MuJoCo envs' ``width``/``height``); ``None``: the
            env's default (480 for MuJoCo).
        out: the folder the video goes to (``<run>/videos`` from the command line); ``None`` writes
            nothing and returns the frames only.

    Returns:
        ``{"video": path or None, "frames": number of frames, "returns": [episode returns],
        "lengths": [episode lengths], "noise": noise, "observations": the episodes' observations
        [steps, obs_dim], "frames_tensor": [T, H, W, 3] uint8 when out is None}``. The trajectory is
        deterministic for a seed; the pixels need not be bit-equal between two envs of one process
        (TorchRL's GymEnv under Mesa's EGL rendered the same InvertedPendulum state with a mean
        difference of 0.4/255 on the machine the test ran on).

    Raises:
        ValueError: an unknown ``noise``, ``noise="adversary"`` for a run without an adversary, or a
            bad count.
    """
    from omegaconf import OmegaConf
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.record import VideoRecorder

    from torchrl_tg._kwargs import check_positive_int
    from torchrl_tg.evaluation.runs import load_run
    from torchrl_tg.training.factories import make_single_env

    if noise not in NOISES:
        raise ValueError(f"noise must be one of {NOISES}, got {noise!r}.")
    check_positive_int("episodes", episodes)
    check_positive_int("max_steps", max_steps)
    loaded = load_run(run, selection=selection)
    models = loaded.models
    env_cfg = loaded.cfg.env
    noise_source = None
    if noise == "none":
        env_cfg = OmegaConf.merge(env_cfg, {"noise": {"distribution": "none", "std": 0.0}})
    elif noise == "adversary":
        if models.adversary is None:
            raise ValueError(f"noise='adversary': {loaded.run!r} was trained without an adversary "
                             f"({loaded.algorithm}); record it with noise='training' or 'none'.")
        noise_source = models.adversary.noise_source(torch.Generator().manual_seed(int(seed)))
    writer = _FrameCapture() if out is None else VideoFileWriter(out, video_format=video_format, fps=fps)
    tag = f"{Path(loaded.run).name}_{noise}_seed{seed}"
    check_positive_int("size", size, allow_none=True)
    env = make_single_env(env_cfg, seed=int(seed), noise_source=noise_source, from_pixels=True,
                          render_size=size)
    recorder = VideoRecorder(logger=writer, tag=tag, in_keys=["pixels"], skip=1)
    env.append_transform(recorder)
    returns, lengths, observations = [], [], []
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(episodes):
                rollout = env.rollout(max_steps, policy=models.actor, break_when_any_done=True)
                returns.append(float(rollout["next", "reward"].sum()))
                lengths.append(int(rollout.shape[-1]))
                observations.append(rollout["next", "observation"])
        n_frames = len(recorder.obs)
        recorder.dump()
    finally:
        env.close()
    result: dict[str, Any] = {"video": str(writer.written[0]) if writer.written else None,
                              "frames": n_frames, "returns": returns, "lengths": lengths, "noise": noise,
                              "observations": torch.cat(observations)}
    if out is None:
        video = writer.videos[0]
        result["frames_tensor"] = (video.squeeze(0) if video.ndim == 5 else video).permute(0, 2, 3, 1)
    return result


class _FrameCapture:
    """A :class:`VideoFileWriter` stand-in that keeps the videos (``record(out=None)``)."""

    written: list[Path] = []

    def __init__(self) -> None:
        self.videos: list[torch.Tensor] = []

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None, **kwargs: Any) -> None:  # noqa: ARG002
        self.videos.append(video)


def main(argv: Sequence[str] | None = None) -> int:
    """``torchrl-tg-record``: parses the arguments and calls :func:`record` into ``<run>/videos``."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: offscreen rendering
    p = argparse.ArgumentParser(prog="torchrl-tg-record", description="Record a video of a trained policy.")
    p.add_argument("run", help="a run folder (or a checkpoint file)")
    p.add_argument("--noise", choices=NOISES, default="training",
                   help="training: the run's velocity noise; none; adversary: the run's trained adversary")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", dest="video_format", choices=("mp4", "gif"), default=None,
                   help="default: mp4 if imageio-ffmpeg is installed, else gif")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--size", type=int, default=None, help="frame width and height (MuJoCo; default 480)")
    p.add_argument("--out", default=None, help="folder for the video (default: <run>/videos)")
    a = p.parse_args(argv)
    from torchrl_tg.run_folder import RunFolder

    out = a.out
    if out is None:
        run = Path(a.run)
        out = (RunFolder.of_checkpoint(run) if run.is_file() else RunFolder(run)).videos
    try:
        result = record(a.run, noise=a.noise, episodes=a.episodes, max_steps=a.max_steps, seed=a.seed,
                        video_format=a.video_format, fps=a.fps, size=a.size, out=out)
    except ValueError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    except Exception as err:  # noqa: BLE001  (no GL backend: one line that says what to install)
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        if "OpenGL" in text or "GL" in type(err).__name__ or "pygame" in text or "EGL" in text:
            p.exit(1, f"{p.prog}: cannot render ({text}); headless MuJoCo needs MUJOCO_GL=egl (libegl1) "
                      "or MUJOCO_GL=osmesa (libosmesa6); CartPole needs pygame\n")
        raise
    print(json.dumps({k: v for k, v in result.items() if k not in ("observations", "frames_tensor")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
