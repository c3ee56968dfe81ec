"""Snapshots of environments that resume them exactly: simulator state, its RNG, episode counters.

A snapshot holds, for each gymnasium simulator, its full state (MuJoCo's integration state via
``mj_getState(mjSTATE_INTEGRATION)``; CartPole's ``state`` and ``steps_beyond_terminated``), its
``np_random`` and the ``TimeLimit`` step counters, plus the generator state of every
:class:`~torchrl_tg.envs.NoisyVelocity` in the env. Everything is a tensor, number, list or dict,
so it saves and loads with ``torch.load(weights_only=True)``. Restoring continues mid-episode
exactly where the snapshot was taken.

- :func:`gym_env_state` / :func:`set_gym_env_state`: one gymnasium env (used by
  :class:`~torchrl_tg.collectors.VectorCollector`);
- :func:`env_snapshot` / :func:`restore_env_snapshot`: a TorchRL env (``TransformedEnv`` of a
  ``GymEnv``, or a ``SerialEnv`` of them), each leaf simulator and its noise generators.

TorchRL's own ``state_dict`` of a collector covers transforms' buffers but not the simulator,
which is why these exist.

Examples:
    >>> import torch
    >>> from torchrl.envs import GymEnv, TransformedEnv
    >>> from torchrl_tg.envs import NoisyVelocity
    >>> from torchrl_tg.envs.snapshot import env_snapshot, restore_env_snapshot
    >>> env = TransformedEnv(GymEnv("CartPole-v1"), NoisyVelocity(0.01, seed=0))
    >>> _ = env.set_seed(0)
    >>> td = env.reset()
    >>> snap = env_snapshot(env)
    >>> _ = torch.manual_seed(0)  # the random actions
    >>> a = env.rollout(5, auto_reset=False, tensordict=td)
    >>> restore_env_snapshot(env, snap)
    >>> _ = torch.manual_seed(0)
    >>> b = env.rollout(5, auto_reset=False, tensordict=td)
    >>> torch.equal(a["next", "observation"], b["next", "observation"])
    True
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torchrl.envs import Compose, EnvBase, SerialEnv, TransformedEnv

from torchrl_tg.envs.noisy_velocity import NoisyVelocity
from torchrl_tg.errors import CheckpointError

__all__ = ["env_snapshot", "gym_env_state", "restore_env_snapshot", "set_gym_env_state"]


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


def _noise_transforms(env: TransformedEnv) -> list[NoisyVelocity]:
    transform = env.transform
    transforms = list(transform) if isinstance(transform, Compose) else [transform]
    return [t for t in transforms if isinstance(t, NoisyVelocity)]


def gym_env_state(gym_env: Any) -> dict[str, Any]:
    """Snapshot of one gymnasium env: simulator state, ``np_random``, ``TimeLimit`` counters.

    Raises:
        CheckpointError: the simulator is neither MuJoCo nor has a ``state`` attribute.
    """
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


def set_gym_env_state(gym_env: Any, state: dict[str, Any]) -> None:
    """Restores :func:`gym_env_state`'s output into ``gym_env``."""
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


def env_snapshot(env: EnvBase) -> list[dict[str, Any]]:
    """Simulator, simulator-RNG and noise-generator state of every leaf env.

    Raises:
        CheckpointError: ``env`` is not a ``TransformedEnv`` of a gym env or a ``SerialEnv`` of them.
    """
    out = []
    for leaf in _leaf_envs(env):
        out.append(
            {
                "gym": gym_env_state(leaf.base_env._env),
                "noise_rng": [t.get_extra_state() for t in _noise_transforms(leaf)],
            }
        )
    return out


def restore_env_snapshot(env: EnvBase, snapshot: list[dict[str, Any]]) -> None:
    """Restores :func:`env_snapshot`'s output into ``env`` (same number of leaf envs).

    Raises:
        CheckpointError: the snapshot has a different number of envs.
    """
    leaves = _leaf_envs(env)
    if len(leaves) != len(snapshot):
        raise CheckpointError(f"checkpoint has {len(snapshot)} envs, this run has {len(leaves)}")
    for leaf, snap in zip(leaves, snapshot):
        set_gym_env_state(leaf.base_env._env, snap["gym"])
        for t, rng in zip(_noise_transforms(leaf), snap["noise_rng"]):
            t.set_extra_state(rng)
