"""Looking at a run as TorchRL, CleanRL and rl_zoo3 users expect (issue 26, item 6): TensorBoard and
MLflow through TorchRL's own loggers (optional extras), and a video of the trained policy
(deterministic, with and without its adversary's noise) through TorchRL's VideoRecorder."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_tg.training.config import ConfigError, compose_config

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "collector.frames_per_batch=64",
    "collector.total_frames=128",
    "algo.num_epochs=1",
    "algo.num_minibatches=2",
    "eval.episodes=1",
    "eval.max_steps=10",
    "eval.interval=64",
    "logger.progress_bar=false",
]


@pytest.fixture(scope="module")
def tb_run(tmp_path_factory):
    """A TG-PPO InvertedPendulum run of two 64-frame batches logged with logger=tensorboard."""
    if importlib.util.find_spec("tensorboard") is None:
        pytest.skip("tensorboard not installed (pip install -e '.[tensorboard]')")
    from torchrl_tg.training.job import run

    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("runs") / "ip_tg"
    run(compose_config(["env=inverted_pendulum", "algo=tg_ppo", "logger=tensorboard", *TINY]), folder)
    return folder


def _scalars(event_dir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(event_dir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_logger_tensorboard_writes_event_files_with_every_batch(tb_run):
    events = list((tb_run / "logs").glob("*/events.out.tfevents.*"))
    assert len(events) == 1, events
    scalars = _scalars(events[0].parent)
    assert {"train/loss_objective", "eval/return_mean", "adversary/kl", "time/fps"} <= set(scalars), sorted(scalars)
    assert [step for step, _ in scalars["train/loss_objective"]] == [64, 128]
    assert [step for step, _ in scalars["adversary/kl"]] == [64, 128]
    from torchrl_tg.training.job import written_outputs

    assert tb_run / "logs" in written_outputs(tb_run)["logs"]


def test_a_missing_optional_logger_is_a_config_error_naming_the_extra(monkeypatch):
    from torchrl_tg.training.config import validate_config

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in ("tensorboard", "mlflow") else real(name, *a))
    for backend in ("tensorboard", "mlflow"):
        with pytest.raises(ConfigError, match=rf"logger.backend.*pip install -e \"\.\[{backend}\]\""):
            validate_config(compose_config([f"logger={backend}"]))


def test_logger_mlflow_logs_metrics_and_params_to_the_run_folder(tmp_path, monkeypatch):
    if importlib.util.find_spec("mlflow") is None:
        pytest.skip("mlflow not installed (pip install -e '.[mlflow]')")
    import mlflow

    from torchrl_tg.training.job import run

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    folder = tmp_path / "cp"
    try:
        run(compose_config(["env=cartpole", "logger=mlflow", *TINY]), folder)
    finally:
        if mlflow.active_run() is not None:
            mlflow.end_run()
    client = mlflow.tracking.MlflowClient(tracking_uri=(folder / "mlruns").resolve().as_uri())
    (exp,) = [e for e in client.search_experiments() if e.name == "torchrl_tg"]
    (r,) = client.search_runs([exp.experiment_id])
    assert r.data.tags["mlflow.runName"].startswith("ppo")
    assert r.data.params["algo.name"] == "ppo" and r.data.params["env.id"] == "CartPole-v1"
    history = client.get_metric_history(r.info.run_id, "train/loss_objective")
    assert [m.step for m in history] == [64, 128]
    with pytest.raises(ConfigError, match="num_seeds > 1"):
        from torchrl_tg.training.config import validate_config

        validate_config(compose_config(["env=cartpole", "logger=mlflow", "num_seeds=2"]))


# ------------------------------------------------------------------ videos
def _render_env() -> dict[str, str]:
    return dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONPATH=str(ROOT))


_NO_GL = "NO-GL:"


def test_record_writes_a_video_deterministic_with_and_without_the_adversary(tb_run):
    """One fresh process (MUJOCO_GL is read when MuJoCo is imported): the command writes a video
    under <run>/videos with a frame per step and the reset frame; the policy's mean action makes
    the same seed replay the same trajectory; the adversary's noise changes it."""
    env = _render_env()
    fmt = "mp4" if importlib.util.find_spec("imageio_ffmpeg") is not None else "gif"
    script = f"""
import json, sys, torch
try:  # an offscreen GL backend for MuJoCo, or a clean skip naming what to install
    import gymnasium as gym
    e = gym.make("InvertedPendulum-v5", render_mode="rgb_array", width=8, height=8)
    e.reset(seed=0)
    assert e.render().shape[-1] == 3
except Exception as err:
    print({_NO_GL!r}, type(err).__name__, str(err).splitlines()[0] if str(err) else "")
    sys.exit(0)
from torchrl_tg.evaluation.record import main, record
run = {str(tb_run)!r}
main([run, "--noise", "adversary", "--max-steps", "20", "--format", {fmt!r}, "--size", "64"])
a = record(run, noise="none", max_steps=20, size=64)
b = record(run, noise="none", max_steps=20, size=64)
c = record(run, noise="adversary", max_steps=20, seed=1, size=64)
n = min(len(a["observations"]), len(c["observations"]))
print(json.dumps(dict(same=torch.equal(a["observations"], b["observations"]),
                      differ=not torch.equal(a["observations"][:n], c["observations"][:n]),
                      video=a["video"], frames=[len(a["frames_tensor"]), a["lengths"][0]],
                      shape=list(a["frames_tensor"].shape))))
"""
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    if lines and lines[-1].startswith(_NO_GL):
        pytest.skip(f"no offscreen GL for MuJoCo (MUJOCO_GL={env['MUJOCO_GL']}: {lines[-1]}); "
                    "apt-get install libegl1 libgl1-mesa-dri (MUJOCO_GL=egl) or libosmesa6 (MUJOCO_GL=osmesa)")
    res = json.loads(lines[-1])
    assert res["same"] and res["differ"] and res["video"] is None and res["shape"][1:] == [64, 64, 3]
    assert res["frames"][0] == res["frames"][1] + 1  # the reset frame, then one per step
    cli = json.loads("\n".join(lines[:-1]))
    video = Path(cli["video"])
    assert video.parent == tb_run / "videos" and video.suffix == f".{fmt}" and video.stat().st_size > 1000
    import imageio.v2 as imageio

    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == cli["frames"] == cli["lengths"][0] + 1 and frames[0].shape[-1] == 3


def test_record_refuses_the_adversary_of_a_baseline(tmp_path):
    from torchrl_tg.evaluation.record import main
    from torchrl_tg.training.job import run

    folder = tmp_path / "ppo"
    run(compose_config(["env=cartpole", *TINY[:1], "collector.total_frames=64", *TINY[2:]]), folder)
    with pytest.raises(SystemExit) as info:
        main([str(folder), "--noise", "adversary"])
    assert info.value.code == 2


def test_record_is_a_console_script():
    import importlib.metadata

    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="console_scripts")}
    if not any(n.startswith("torchrl-tg-") for n in eps):
        pytest.skip("torchrl_tg installed without its scripts (re-run pip install -e .)")
    assert eps["torchrl-tg-record"] == "torchrl_tg.evaluation.record:main"
