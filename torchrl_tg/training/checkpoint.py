"""Checkpoints that resume a run exactly, loaded with ``torch.load(weights_only=True)``.

A checkpoint holds the networks (policy, critic, adversary, normaliser and reward-scaler state),
the optimisers, the frame and iteration counters, the config, every RNG the run draws from
(torch's global generator and each ``NoisyVelocity`` generator) and a snapshot of the environments
themselves: the simulator state (MuJoCo's full integration state via ``mj_getState``; CartPole's
``state``), the simulator's ``np_random``, the ``TimeLimit`` step counters and the collector's carried
step tensordict. Resuming therefore continues mid-episode exactly where the run stopped, so a run
split in two ends with the same parameters as one uninterrupted run (tested).

TorchRL's own collector ``state_dict`` covers transforms' buffers but not the simulator, which is
why the snapshot is written here. It reads ``Collector._carrier``, a private attribute of torchrl
0.14 (pinned in ``pyproject.toml``; ``tests/test_train.py`` exercises it).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase, SerialEnv, TransformedEnv

#: Config fields that must match between a checkpoint and the run that resumes it.
STRUCTURAL_FIELDS = (
    "env.id",
    "env.noise.distribution",
    "env.noise.std",
    "env.noise.velocity_indices",
    "algo.name",
    "algo.hidden_sizes",
    "algo.activation",
    "algo.normalize_observations",
    "algo.normalize_rewards",
    "adversary.num_sigma_points",
    "adversary.hidden_sizes",
    "adversary.ratio_mode",
    "collector.num_envs",
    "collector.num_workers",
    "collector.frames_per_batch",
)

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used for this run; the message says why."""


def _get(cfg: dict, dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def structural_signature(cfg: dict) -> dict[str, Any]:
    """The values of :data:`STRUCTURAL_FIELDS` in a plain-dict config (adversary fields only for tg_*)."""
    sig = {}
    for f in STRUCTURAL_FIELDS:
        if f.startswith("adversary.") and not str(_get(cfg, "algo.name")).startswith("tg_"):
            continue
        sig[f] = _get(cfg, f)
    return sig


# ------------------------------------------------------------------------ environment snapshot
def _leaf_envs(env: EnvBase) -> list[TransformedEnv]:
    """The per-simulator ``TransformedEnv`` instances inside ``env`` (SerialEnv unrolled)."""
    if isinstance(env, SerialEnv):
        if env.is_closed:
            env.start()
        return [leaf for sub in env._envs for leaf in _leaf_envs(sub)]
    if isinstance(env, TransformedEnv):
        if isinstance(env.base_env, SerialEnv):
            return _leaf_envs(env.base_env)
        return [env]
    raise CheckpointError(f"cannot snapshot an env of type {type(env).__name__}")


def _noise_transforms(env: TransformedEnv) -> list:
    from torchrl_tg.envs import NoisyVelocity

    return [t for t in env.transform if isinstance(t, NoisyVelocity)]


def _gym_state(gym_env) -> dict[str, Any]:
    u = gym_env.unwrapped
    state: dict[str, Any] = {"np_random": u.np_random.bit_generator.state}
    if hasattr(u, "model") and hasattr(u, "data"):
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(u.model, spec))
        mujoco.mj_getState(u.model, u.data, buf, spec)
        state["mujoco"] = torch.from_numpy(buf)
    elif hasattr(u, "state"):
        state["state"] = None if u.state is None else torch.as_tensor(np.asarray(u.state, np.float64))
        state["steps_beyond_terminated"] = getattr(u, "steps_beyond_terminated", None)
    else:
        raise CheckpointError(f"no snapshot rule for simulator {type(u).__name__}")
    steps, wrapper = [], gym_env
    while hasattr(wrapper, "env"):
        if hasattr(wrapper, "_elapsed_steps"):
            steps.append(wrapper._elapsed_steps)
        wrapper = wrapper.env
    state["elapsed_steps"] = steps
    return state


def _set_gym_state(gym_env, state: dict[str, Any]) -> None:
    u = gym_env.unwrapped
    u.np_random.bit_generator.state = state["np_random"]
    if "mujoco" in state:
        import mujoco

        mujoco.mj_setState(u.model, u.data, state["mujoco"].numpy(), mujoco.mjtState.mjSTATE_INTEGRATION)
    else:
        u.state = None if state["state"] is None else state["state"].numpy().copy()
        u.steps_beyond_terminated = state["steps_beyond_terminated"]
    wrapper, steps = gym_env, list(state["elapsed_steps"])
    while hasattr(wrapper, "env"):
        if hasattr(wrapper, "_elapsed_steps"):
            wrapper._elapsed_steps = steps.pop(0)
        wrapper = wrapper.env


def gym_env_state(gym_env) -> dict[str, Any]:
    """Snapshot of one gymnasium env: simulator state, ``np_random``, ``TimeLimit`` counters.

    Public name of the helper :func:`env_snapshot` uses per leaf env (also used by
    :class:`~torchrl_tg.collectors.VectorCollector`).
    """
    return _gym_state(gym_env)


def set_gym_env_state(gym_env, state: dict[str, Any]) -> None:
    """Restores :func:`gym_env_state`'s output into ``gym_env``."""
    _set_gym_state(gym_env, state)


def env_snapshot(env: EnvBase) -> list[dict[str, Any]]:
    """Simulator, simulator-RNG and noise-generator state of every leaf env."""
    out = []
    for leaf in _leaf_envs(env):
        out.append(
            {
                "gym": _gym_state(leaf.base_env._env),
                "noise_rng": [t.get_extra_state() for t in _noise_transforms(leaf)],
            }
        )
    return out


def restore_env_snapshot(env: EnvBase, snapshot: list[dict[str, Any]]) -> None:
    leaves = _leaf_envs(env)
    if len(leaves) != len(snapshot):
        raise CheckpointError(f"checkpoint has {len(snapshot)} envs, this run has {len(leaves)}")
    for leaf, snap in zip(leaves, snapshot):
        _set_gym_state(leaf.base_env._env, snap["gym"])
        for t, rng in zip(_noise_transforms(leaf), snap["noise_rng"]):
            t.set_extra_state(rng)


# ----------------------------------------------------------------------------------- save/load
def save_checkpoint(
    path: str | os.PathLike,
    *,
    config: dict,
    models_state: dict,
    optimizers: dict[str, torch.optim.Optimizer],
    frames: int,
    iteration: int,
    collector=None,
    extra: dict | None = None,
) -> Path:
    """Writes a checkpoint atomically (temp file + rename) so a crash never leaves a torn file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "config": config,
        "signature": structural_signature(config),
        "models": models_state,
        "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
        "frames": int(frames),
        "iteration": int(iteration),
        "torch_rng": torch.get_rng_state(),
        "extra": extra or {},
    }
    if collector is not None and callable(getattr(collector, "collector_state", None)):
        # torchrl_tg's own collectors (VectorCollector) snapshot themselves
        payload["collector_state"] = collector.collector_state()
    elif collector is not None and getattr(collector, "_carrier", None) is not None:
        carrier = collector._carrier.cpu()
        payload["carrier"] = {
            "batch_size": list(carrier.batch_size),
            "data": carrier.flatten_keys("/").to_dict(),
        }
        payload["env"] = env_snapshot(collector.env)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def resolve_checkpoint_path(path: str | os.PathLike) -> Path:
    """Accepts a checkpoint file or a run directory (uses ``<dir>/checkpoints/last.pt``)."""
    p = Path(path)
    if p.is_dir():
        p = p / "checkpoints" / "last.pt"
    if not p.is_file():
        raise CheckpointError(f"resume: no checkpoint at {str(path)!r} (looked for {str(p)!r})")
    return p


def load_checkpoint(path: str | os.PathLike, *, config: dict) -> dict[str, Any]:
    """Loads with ``weights_only=True`` and refuses a checkpoint from an incompatible config.

    Raises:
        CheckpointError: unreadable file, unknown format, or structural config fields that differ
            (each listed with the checkpoint's and this run's value).
    """
    p = resolve_checkpoint_path(path)
    try:
        payload = torch.load(p, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001  (any unpickling error means "not our checkpoint")
        raise CheckpointError(f"resume: {str(p)!r} is not a readable torchrl_tg checkpoint ({err})") from err
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"resume: {str(p)!r} is not a torchrl_tg checkpoint (format {FORMAT_VERSION})")
    mine = structural_signature(config)
    theirs = payload["signature"]
    diffs = [f"{k}: checkpoint={theirs.get(k)!r}, this run={v!r}" for k, v in mine.items() if theirs.get(k) != v]
    if diffs:
        raise CheckpointError(
            f"resume: checkpoint {str(p)!r} comes from an incompatible config:\n  " + "\n  ".join(diffs)
        )
    return payload


def restore_collector_state(collector, payload: dict[str, Any]) -> None:
    """Puts the carried step tensordict and the simulators back where the checkpoint left them."""
    if "collector_state" in payload:
        if not callable(getattr(collector, "load_collector_state", None)):
            raise CheckpointError(
                "resume: the checkpoint was written by collector.backend=vector; resume it with the "
                "same backend"
            )
        collector.load_collector_state(payload["collector_state"])
        return
    if "carrier" not in payload:
        return
    if getattr(collector, "_carrier", None) is None:
        raise CheckpointError(
            "resume: the checkpoint was written by a TorchRL collector (collector.backend=single or "
            "multisync); resume it with the same backend"
        )
    carrier = TensorDict(payload["carrier"]["data"], batch_size=payload["carrier"]["batch_size"])
    collector._carrier.update_(carrier.unflatten_keys("/"))
    restore_env_snapshot(collector.env, payload["env"])
