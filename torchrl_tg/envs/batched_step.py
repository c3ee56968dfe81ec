"""One step of ``n`` gymnasium MuJoCo locomotion envs, their Python done once on ``[n]`` arrays.

Why this exists
---------------
Gymnasium steps its MuJoCo envs one at a time (``SyncVectorEnv`` loops over ``env.step``), and
MuJoCo's own batch API (``mujoco.rollout``) has no hook between steps for the policy and the
velocity noise. About half of a ``Hopper-v5`` ``env.step`` through ``gym.make``'s wrappers is
``mj_step``; the rest is the env's Python (reward, health checks, observation, info dict) and three
wrappers (``docs/results/seed_batching/2026-12-18-batched-step/README.md``). For a seed group stepping
``S x num_envs`` envs per policy call this Python is the largest cost left in collection
(``docs/results/seed_batching/``).

:class:`BatchedMujocoStep` keeps the C calls per env (``data.ctrl[:] = a``, ``mj_step``,
``mj_rnePostConstraint``, exactly as ``MujocoEnv._step_mujoco_simulation``) and does the rest for
all envs at once, with the same numpy operations on the same dtypes, so that observations,
rewards, ``terminated`` and ``truncated`` are **bitwise** those of ``env.step``
(``tests/test_batched_step.py`` steps both side by side, with perturbations, terminations, time
limits and resets). Each env's ``TimeLimit`` counter is advanced as the wrapper would, so
snapshots (:mod:`torchrl_tg.envs.snapshot`) and a later ``env.step`` carry on unchanged.

It serves only what it reproduces, and :meth:`BatchedMujocoStep.for_envs` returns ``None``
otherwise (the caller then loops over ``env.step``):

- the env classes of ``Hopper-v5``, ``Walker2d-v5`` and ``HalfCheetah-v5`` themselves (not
  subclasses, which may override ``step``), all ``n`` the same class with equal settings;
- wrapped only by ``gym.make``'s ``TimeLimit`` (at most one), ``OrderEnforcing`` and
  ``PassiveEnvChecker``;
- ``render_mode=None`` and fewer than 8 actuators (numpy sums fewer than 8 numbers in order, so a
  row sum over ``[n, nu]`` is the 1-D sum of each row).

Example:
    >>> import gymnasium as gym, numpy as np
    >>> envs = [gym.make("Hopper-v5") for _ in range(2)]
    >>> for i, e in enumerate(envs):
    ...     _ = e.reset(seed=i)
    >>> _ = [e.step(np.zeros(3, np.float32)) for e in envs]  # the passive checker's first step
    >>> stepper = BatchedMujocoStep.for_envs(envs)
    >>> obs = np.empty((2, 11), np.float32)
    >>> reward, terminated, truncated = stepper.step(np.zeros((2, 3), np.float32), obs)
    >>> reward.shape, terminated.tolist(), truncated.tolist()
    ((2,), [False, False], [False, False])
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["BatchedMujocoStep"]

# numpy adds fewer than 8 numbers sequentially (pairwise summation starts at 8): only then is a
# row sum of [n, nu] the same bits as the env's 1-D np.sum
_MAX_ACTUATORS = 8


def _specs() -> dict[type, str]:
    """Env class -> health rule ("hopper", "walker" or "none": HalfCheetah never terminates)."""
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
    from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
    from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

    return {HopperEnv: "hopper", Walker2dEnv: "walker", HalfCheetahEnv: "none"}


def _wrappers(env: Any) -> tuple[list[Any], Any] | None:
    """``env``'s wrappers (outermost first) and the base env, or ``None`` for other wrappers or a
    second ``TimeLimit`` (one counter per env is what :meth:`BatchedMujocoStep.step` advances)."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    chain = []
    while hasattr(env, "env"):
        if type(env) not in (TimeLimit, OrderEnforcing, PassiveEnvChecker):
            return None
        chain.append(env)
        env = env.env
    if sum(type(w) is TimeLimit for w in chain) > 1:
        return None
    return chain, env


def _settings(base: Any, rule: str) -> tuple:
    """What the env's step reads besides its state; envs batched together must agree on it."""
    s = (base.frame_skip, base.dt, base.model.nq, base.model.nv, base.model.nu,
         base._forward_reward_weight, base._ctrl_cost_weight,
         base._exclude_current_positions_from_observation)
    if rule != "none":
        s += (base._healthy_reward, base._terminate_when_unhealthy, base._healthy_z_range,
              base._healthy_angle_range)
    if rule == "hopper":
        s += (base._healthy_state_range,)
    return s


class BatchedMujocoStep:
    """Steps ``n`` envs of one gymnasium MuJoCo locomotion class; see the module docstring.

    Build it with :meth:`for_envs`. Before :meth:`step`, every env must have been reset and
    stepped once through ``env.step`` (gymnasium's ``PassiveEnvChecker`` checks the first step);
    :meth:`ready` says whether that is so.
    """

    def __init__(self, bases: Sequence[Any], chains: Sequence[list[Any]], rule: str) -> None:
        import mujoco
        from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

        self._mj_step, self._mj_rne_post = mujoco.mj_step, mujoco.mj_rnePostConstraint
        b0 = bases[0]
        self.num_envs = n = len(bases)
        self._rule = rule
        # each env's model, data and buffer views, looked up once (MjData's arrays never move)
        self._per_env = [(b.model, b.data, b.data.ctrl, b.data.qpos, b.data.qvel) for b in bases]
        self._frame_skip = int(b0.frame_skip)
        self._dt = b0.dt
        self._start = 1 if b0._exclude_current_positions_from_observation else 0
        self._nq = int(b0.model.nq)
        self._forward_weight = b0._forward_reward_weight
        self._ctrl_weight = b0._ctrl_cost_weight
        if rule != "none":
            self._healthy_reward = b0._healthy_reward
            self._terminate = b0._terminate_when_unhealthy
            self._z_range = b0._healthy_z_range
            self._angle_range = b0._healthy_angle_range
        if rule == "hopper":
            self._state_range = b0._healthy_state_range
        self._time_limits = [next((w for w in c if type(w) is TimeLimit), None) for c in chains]
        self._checkers = [w for c in chains for w in c if type(w) is PassiveEnvChecker]
        self._orders = [w for c in chains for w in c if type(w) is OrderEnforcing]
        self._qpos = np.empty((n, self._nq), np.float64)
        self._qvel = np.empty((n, int(b0.model.nv)), np.float64)
        self._x_before = np.empty(n, np.float64)
        self._elapsed = np.zeros(n, np.int64)
        self._never = np.zeros(n, bool)  # HalfCheetah's terminated (read only)
        self._never.flags.writeable = False
        self._limits = np.array([np.iinfo(np.int64).max if w is None else w._max_episode_steps
                                 for w in self._time_limits], np.int64)

    @classmethod
    def for_envs(cls, envs: Sequence[Any]) -> BatchedMujocoStep | None:
        """A batched step for ``envs``, or ``None`` when it would not reproduce ``env.step``.

        Args:
            envs: gymnasium envs, as ``gym.make`` returns them.
        """
        specs = _specs()
        bases, chains, rule, settings = [], [], None, None
        for env in envs:
            found = _wrappers(env)
            if found is None:
                return None
            chain, base = found
            r = specs.get(type(base))
            if r is None or (rule is not None and r != rule) or base.render_mode is not None:
                return None
            s = (type(base), *_settings(base, r))
            if settings is not None and s != settings:
                return None
            if base.model.nu >= _MAX_ACTUATORS:
                return None
            rule, settings = r, s
            bases.append(base)
            chains.append(chain)
        if not bases:
            return None
        return cls(bases, chains, rule)

    def ready(self) -> bool:
        """Whether every env has been reset and has had its checked first step."""
        return all(w.checked_step for w in self._checkers) and all(w._has_reset for w in self._orders)

    def _observe(self, rows: np.ndarray | slice, out: np.ndarray) -> None:
        """The envs' ``_get_obs()`` from the ``[n]`` state buffers, cast into ``out``'s dtype."""
        p = self._nq - self._start
        out[:, :p] = self._qpos[rows, self._start:]
        vel = self._qvel[rows]
        out[:, p:] = vel if self._rule == "none" else np.clip(vel, -10, 10)

    def step(self, actions: np.ndarray, obs_out: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``env.step(actions[i])`` for every env.

        Args:
            actions: ``[n, nu]`` actions (the dtype ``env.step`` would get: it shapes the reward's
                rounding).
            obs_out: ``[n, obs_dim]`` array the observations are written into.

        Returns:
            ``reward`` (float64), ``terminated`` and ``truncated`` (bool), each ``[n]``; copy
            ``terminated`` before writing to it (HalfCheetah's is one shared read-only array).
        """
        qpos, qvel, xb = self._qpos, self._qvel, self._x_before
        mj_step, rne, fs = self._mj_step, self._mj_rne_post, self._frame_skip
        for i, (m, d, ctrl, q, v) in enumerate(self._per_env):
            xb[i] = q[0]
            ctrl[:] = actions[i]
            mj_step(m, d, nstep=fs)
            rne(m, d)
            qpos[i] = q
            qvel[i] = v
        for i, w in enumerate(self._time_limits):
            if w is not None:
                w._elapsed_steps += 1
                self._elapsed[i] = w._elapsed_steps
        truncated = self._elapsed >= self._limits
        self._observe(slice(None), obs_out)
        # the env's reward, op for op: (x_after - x_before) / dt, weight * v, then a float32
        # control cost (python float * float32 stays float32) subtracted in float64
        forward = self._forward_weight * ((qpos[:, 0] - xb) / self._dt)
        ctrl_cost = self._ctrl_weight * np.sum(np.square(actions), axis=1)
        if self._rule == "none":
            return forward - ctrl_cost, self._never, truncated
        z, angle = qpos[:, 1], qpos[:, 2]
        healthy = ((self._z_range[0] < z) & (z < self._z_range[1])
                   & (self._angle_range[0] < angle) & (angle < self._angle_range[1]))
        if self._rule == "hopper":
            lo, hi = self._state_range
            state = np.concatenate((qpos[:, 2:], qvel), axis=1)
            healthy &= np.all((lo < state) & (state < hi), axis=1)
        reward = (forward + healthy * self._healthy_reward) - ctrl_cost
        terminated = ~healthy & bool(self._terminate)
        return reward, terminated, truncated

    def perturb(self, rows: np.ndarray, index: np.ndarray | None, noise: np.ndarray,
                obs_out: np.ndarray) -> None:
        """:func:`~torchrl_tg.envs.noise.perturb_velocity` for the envs ``rows``, after :meth:`step`.

        Adds ``noise`` (float32 ``[len(rows), D]``) to the velocities ``index`` of the state
        :meth:`step` left (in float64, as ``perturb_velocity`` does), writes them back to
        ``data.qvel`` and writes the observations into ``obs_out[rows]`` (``obs_out`` is
        ``[n, obs_dim]``). Valid for :class:`~torchrl_tg.envs.MujocoAdapter` without ``forward``:
        nothing but ``data.qvel`` changes.
        """
        if len(rows) == 0:
            return
        qvel = self._qvel
        if index is None:
            qvel[rows] += noise
        else:
            qvel[np.ix_(rows, index)] += noise
        for i in rows.tolist():
            self._per_env[i][4][:] = qvel[i]  # data.qvel
        obs = np.empty((len(rows), obs_out.shape[1]), obs_out.dtype)
        self._observe(rows, obs)
        obs_out[rows] = obs
