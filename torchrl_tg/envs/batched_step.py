"""One step of ``n`` gymnasium MuJoCo envs, their Python done once on ``[n]`` arrays.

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

- the env classes themselves (not subclasses, which may override ``step``), all ``n`` the same
  class with equal settings, of these envs (each tested bitwise against ``env.step``, with
  default and other settings):

  ==========================  ================================================================
  env ids                     what its step computes, on ``[n]`` arrays
  ==========================  ================================================================
  ``Hopper-v4/v5``            forward + healthy - ctrl cost; z, angle and state-range health
  ``Walker2d-v4/v5``          forward + healthy - ctrl cost; z and angle health
  ``HalfCheetah-v4/v5``       forward - ctrl cost; never terminates
  ``Ant-v4/v5``               torso ``xpos`` forward + healthy - ctrl (- contact) cost; finite
                              state and z health; clipped ``cfrc_ext`` observed where the env
                              does (v5 by default, v4 with ``use_contact_forces``)
  ``InvertedPendulum-v4/v5``  1 (v4) or ``not terminated`` (v5); finite, ``|qpos[1]| <= 0.2``
  ``Reacher-v4/v5``           -distance - ctrl cost (v4: distance before the step, v5: after);
                              ``cos``/``sin`` of the arm angles; never terminates
  ==========================  ================================================================

  The v4 envs pay ``healthy_reward`` on every step, the falling one included, when
  ``terminate_when_unhealthy`` (v5: only while healthy). Reacher's ``np.linalg.norm`` is called
  per env (its ``dot`` is BLAS's, whose order of additions is not numpy's to promise);
  ``cos``/``sin`` of the ``[n, 2]`` angles give each row's own bits (the bitwise tests check
  it). Sums over actions and contact forces follow numpy's pairwise
  order (``_row_sums``, tested against ``np.sum`` for every length up to 128, where it stops);
- wrapped only by ``gym.make``'s ``TimeLimit`` (at most one), ``OrderEnforcing`` and
  ``PassiveEnvChecker``;
- ``render_mode=None``, at most 128 actuators and 128 contact-force entries (``6 nbody``).

Every env that the MuJoCo experiments use (v4 and v5 of the six above) is batched; any other
env (e.g. Humanoid, Swimmer, CartPole) keeps the ``env.step`` loop.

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

# numpy's pairwise summation (``pairwise_sum`` in numpy/_core/src/umath/loops_utils.h.src): one
# running sum under 8 numbers, 8 interleaved accumulators up to 128, halves above
_PAIRWISE_BLOCK = 128


def _row_sums(x: np.ndarray) -> np.ndarray:
    """``[np.sum(row) for row in x]`` for ``x`` ``[n, m]`` (``m <= 128``), bit for bit, as column
    operations: numpy's own order of additions for a 1-D sum of ``m`` numbers."""
    m = x.shape[1]
    if m < 8:
        return np.sum(x, axis=1)  # a running sum along each row
    r = [x[:, j].copy() for j in range(8)]
    i = 8
    while i < m - m % 8:
        for j in range(8):
            r[j] += x[:, i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for k in range(i, m):
        res += x[:, k]
    return res


def _specs() -> dict[type, tuple[str, int]]:
    """Env class -> (kind, gymnasium version)."""
    from gymnasium.envs.mujoco import (
        ant_v4,
        ant_v5,
        half_cheetah_v4,
        half_cheetah_v5,
        hopper_v4,
        hopper_v5,
        inverted_pendulum_v4,
        inverted_pendulum_v5,
        reacher_v4,
        reacher_v5,
        walker2d_v4,
        walker2d_v5,
    )

    return {
        hopper_v4.HopperEnv: ("hopper", 4), hopper_v5.HopperEnv: ("hopper", 5),
        walker2d_v4.Walker2dEnv: ("walker", 4), walker2d_v5.Walker2dEnv: ("walker", 5),
        half_cheetah_v4.HalfCheetahEnv: ("cheetah", 4), half_cheetah_v5.HalfCheetahEnv: ("cheetah", 5),
        ant_v4.AntEnv: ("ant", 4), ant_v5.AntEnv: ("ant", 5),
        inverted_pendulum_v4.InvertedPendulumEnv: ("pendulum", 4),
        inverted_pendulum_v5.InvertedPendulumEnv: ("pendulum", 5),
        reacher_v4.ReacherEnv: ("reacher", 4), reacher_v5.ReacherEnv: ("reacher", 5),
    }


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


def _ant_contact(base: Any, version: int) -> bool:
    """Whether an Ant observes (v5) or pays for (v4) contact forces."""
    if version == 4:
        return bool(base._use_contact_forces)
    return bool(base._include_cfrc_ext_in_observation)


def _settings(base: Any, kind: str, version: int) -> tuple:
    """What the env's step reads besides its state; envs batched together must agree on it."""
    m = base.model
    s = (type(base), base.frame_skip, base.dt, m.nq, m.nv, m.nu, m.nbody)
    if kind in ("hopper", "walker", "cheetah", "ant"):
        s += (base._ctrl_cost_weight, base._exclude_current_positions_from_observation)
    if kind in ("hopper", "walker", "cheetah") or (kind == "ant" and version == 5):
        s += (base._forward_reward_weight,)
    if kind in ("hopper", "walker", "ant"):
        s += (base._healthy_reward, base._terminate_when_unhealthy, base._healthy_z_range)
    if kind in ("hopper", "walker"):
        s += (base._healthy_angle_range,)
    if kind == "hopper":
        s += (base._healthy_state_range,)
    if kind == "ant":
        body = base._main_body if version == 5 else "torso"
        s += (base._contact_cost_weight, base._contact_force_range, _ant_contact(base, version),
              int(m.body(body).id))
    if kind == "reacher" and version == 5:
        s += (base._reward_dist_weight, base._reward_control_weight)
    return s


def _shared_models(bases: Sequence[Any]) -> list[Any]:
    """Per env, the first env's model among those equal to its own (``mj_saveModel``'s bytes)."""
    import mujoco

    first: dict[bytes, Any] = {}
    models = []
    for b in bases:
        buf = np.empty(mujoco.mj_sizeModel(b.model), np.uint8)
        mujoco.mj_saveModel(b.model, None, buf)
        models.append(first.setdefault(buf.tobytes(), b.model))
    return models


class BatchedMujocoStep:
    """Steps ``n`` envs of one gymnasium MuJoCo class; see the module docstring.

    Build it with :meth:`for_envs`. Before :meth:`step`, every env must have been reset and
    stepped once through ``env.step`` (gymnasium's ``PassiveEnvChecker`` checks the first step);
    :meth:`ready` says whether that is so.
    """

    def __init__(self, bases: Sequence[Any], chains: Sequence[list[Any]], kind: str,
                 version: int, share_models: bool = False) -> None:
        import mujoco
        from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

        self._mj_step, self._mj_rne_post = mujoco.mj_step, mujoco.mj_rnePostConstraint
        b0 = bases[0]
        self.num_envs = n = len(bases)
        self._kind, self._version = kind, version
        models = _shared_models(bases) if share_models else [b.model for b in bases]
        #: how many distinct MjModels the step reads (one per env unless shared)
        self.num_models = len({id(m) for m in models})
        # each env's model, data and buffer views, looked up once (MjData's arrays never move)
        self._per_env = [(m, b.data, b.data.ctrl, b.data.qpos, b.data.qvel) for m, b in zip(models, bases)]
        self._xpos = [b.data.xpos for b in bases]
        self._cfrc_views = [b.data.cfrc_ext for b in bases]
        self._frame_skip = int(b0.frame_skip)
        self._dt = b0.dt
        self._nq, nv = int(b0.model.nq), int(b0.model.nv)
        self._start = 0
        if kind in ("hopper", "walker", "cheetah", "ant"):
            excluded = 1 if kind != "ant" else 2
            self._start = excluded if b0._exclude_current_positions_from_observation else 0
            self._ctrl_weight = b0._ctrl_cost_weight
        if kind in ("hopper", "walker", "cheetah") or (kind == "ant" and version == 5):
            self._forward_weight = b0._forward_reward_weight
        if kind in ("hopper", "walker", "ant"):
            self._healthy_reward = b0._healthy_reward
            self._terminate = b0._terminate_when_unhealthy
            self._z_range = b0._healthy_z_range
        if kind in ("hopper", "walker"):
            self._angle_range = b0._healthy_angle_range
        if kind == "hopper":
            self._state_range = b0._healthy_state_range
        self._contact = False
        if kind == "ant":
            self._body = int(b0.model.body(b0._main_body if version == 5 else "torso").id)
            self._contact = _ant_contact(b0, version)
            self._contact_weight = b0._contact_cost_weight
            self._force_range = b0._contact_force_range
            self._cfrc = np.zeros((n, int(b0.model.nbody), 6), np.float64)
        if kind == "reacher":
            self._fingertip = int(b0.model.body("fingertip").id)
            self._target = int(b0.model.body("target").id)
            self._vec = np.zeros((n, 3), np.float64)  # fingertip - target after the step
            self._norms = np.zeros(n, np.float64)
            if version == 5:
                self._dist_weight = b0._reward_dist_weight
                self._control_weight = b0._reward_control_weight
        self._time_limits = [next((w for w in c if type(w) is TimeLimit), None) for c in chains]
        self._checkers = [w for c in chains for w in c if type(w) is PassiveEnvChecker]
        self._orders = [w for c in chains for w in c if type(w) is OrderEnforcing]
        # (zeros, not empty: a subset step computes every row's reward from these buffers)
        self._qpos = np.zeros((n, self._nq), np.float64)
        self._qvel = np.zeros((n, nv), np.float64)
        self._x_before = np.zeros(n, np.float64)
        self._x_after = np.zeros(n, np.float64)
        self._elapsed = np.zeros(n, np.int64)
        self._never = np.zeros(n, bool)  # terminated of HalfCheetah and Reacher (read only)
        self._never.flags.writeable = False
        self._limits = np.array([np.iinfo(np.int64).max if w is None else w._max_episode_steps
                                 for w in self._time_limits], np.int64)

    @classmethod
    def for_envs(cls, envs: Sequence[Any], *, share_models: bool = False) -> BatchedMujocoStep | None:
        """A batched step for ``envs``, or ``None`` when it would not reproduce ``env.step``.

        Args:
            envs: gymnasium envs, as ``gym.make`` returns them.

        Keyword Args:
            share_models (bool): step the envs whose models are equal now (byte for byte, as
                ``mj_saveModel`` writes them) with one of those models. ``mj_step`` reads the model
                and writes only ``data``, so the bits are those of each env's own model; what it
                saves is cache: 128 HalfCheetah models are 66 MB, and ``mj_step`` cycling through
                them ran ~1.3x slower per env than with one
                (``docs/results/evaluation_speed/2026-12-20-step-overheads/mj_cache.py``). Only
                while no model is changed: a model written after this call (a parameter shift
                entered later) is not seen by the envs that share another one. Default ``False``.
        """
        specs = _specs()
        bases, chains, spec, settings = [], [], None, None
        for env in envs:
            found = _wrappers(env)
            if found is None:
                return None
            chain, base = found
            sp = specs.get(type(base))
            if sp is None or (spec is not None and sp != spec) or base.render_mode is not None:
                return None
            if base.model.nu > _PAIRWISE_BLOCK or 6 * base.model.nbody > _PAIRWISE_BLOCK:
                return None  # sums that _row_sums does not reproduce (the ctrl and contact costs)
            s = _settings(base, *sp)
            if settings is not None and s != settings:
                return None
            spec, settings = sp, s
            bases.append(base)
            chains.append(chain)
        if not bases:
            return None
        return cls(bases, chains, *spec, share_models=share_models)

    def ready(self) -> bool:
        """Whether every env has been reset and has had its checked first step."""
        return all(w.checked_step for w in self._checkers) and all(w._has_reset for w in self._orders)

    def _observe(self, rows: np.ndarray | slice, out: np.ndarray) -> None:
        """The envs' ``_get_obs()`` from the ``[n]`` state buffers, cast into ``out``'s dtype."""
        kind = self._kind
        qpos, vel = self._qpos[rows], self._qvel[rows]
        if kind == "reacher":  # cos(q[:2]), sin(q[:2]), qpos[2:], qvel[:2], fingertip - target
            out[:, 0:2] = np.cos(qpos[:, :2])
            out[:, 2:4] = np.sin(qpos[:, :2])
            out[:, 4:6] = qpos[:, 2:]
            out[:, 6:8] = vel[:, :2]
            out[:, 8:] = self._vec[rows, : out.shape[1] - 8]  # v4: 3 entries, v5: 2
            return
        p = self._nq - self._start
        out[:, :p] = qpos[:, self._start:]
        if kind in ("hopper", "walker"):
            vel = np.clip(vel, -10, 10)
        out[:, p:p + vel.shape[1]] = vel
        if self._contact:  # clip(cfrc_ext) flattened: v4 every body, v5 from body 1 on
            lo, hi = self._force_range
            forces = np.clip(self._cfrc[rows, (1 if self._version == 5 else 0):], lo, hi)
            out[:, p + vel.shape[1]:] = forces.reshape(len(forces), -1)

    def _simulate(self, actions: np.ndarray, rows: np.ndarray | None = None) -> None:
        """``do_simulation`` for every env (or the envs ``rows``), reading what each kind's reward
        needs around it."""
        qpos, qvel, xb, xa = self._qpos, self._qvel, self._x_before, self._x_after
        mj_step, rne, fs, kind = self._mj_step, self._mj_rne_post, self._frame_skip, self._kind
        per_env = self._per_env
        order = range(self.num_envs) if rows is None else rows.tolist()
        if kind in ("hopper", "walker", "cheetah"):
            for i in order:
                m, d, ctrl, q, v = per_env[i]
                xb[i] = q[0]
                ctrl[:] = actions[i]
                mj_step(m, d, nstep=fs)
                rne(m, d)
                qpos[i] = q
                qvel[i] = v
            xa[:] = qpos[:, 0]
        elif kind == "ant":  # the main body's x position (xpos: from the last substep's start)
            b, cfrc, xposes = self._body, self._cfrc, self._xpos
            for i in order:
                m, d, ctrl, q, v = per_env[i]
                xpos = xposes[i]
                xb[i] = xpos[b, 0]
                ctrl[:] = actions[i]
                mj_step(m, d, nstep=fs)
                rne(m, d)
                xa[i] = xpos[b, 0]
                qpos[i] = q
                qvel[i] = v
                cfrc[i] = self._cfrc_views[i]
        elif kind == "reacher":
            f, g, vec, norms, norm = self._fingertip, self._target, self._vec, self._norms, np.linalg.norm
            before = self._version == 4  # v4's distance reward is read before the step
            for i in order:
                m, d, ctrl, q, v = per_env[i]
                xpos = self._xpos[i]
                if before:
                    norms[i] = norm(xpos[f] - xpos[g])
                ctrl[:] = actions[i]
                mj_step(m, d, nstep=fs)
                rne(m, d)
                vec[i] = xpos[f] - xpos[g]
                if not before:
                    norms[i] = norm(vec[i])
                qpos[i] = q
                qvel[i] = v
        else:
            for i in order:
                m, d, ctrl, q, v = per_env[i]
                ctrl[:] = actions[i]
                mj_step(m, d, nstep=fs)
                rne(m, d)
                qpos[i] = q
                qvel[i] = v

    def step(self, actions: np.ndarray, obs_out: np.ndarray,
             rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``env.step(actions[i])`` for every env, or for the envs ``rows`` only.

        Args:
            actions: ``[n, nu]`` actions (the dtype ``env.step`` would get: it shapes the reward's
                rounding).
            obs_out: ``[n, obs_dim]`` array the observations are written into.
            rows: the envs to step (sorted indices, each once; default all). The others are not
                stepped (their time limits do not advance); their entries of the outputs hold
                stale values: read ``rows``' entries only.

        Returns:
            ``reward`` (float64), ``terminated`` and ``truncated`` (bool), each ``[n]``; copy
            ``terminated`` before writing to it (HalfCheetah's and Reacher's is one shared
            read-only array).
        """
        self._simulate(actions, rows)
        limits = self._time_limits
        for i in (range(self.num_envs) if rows is None else rows.tolist()):
            w = limits[i]
            if w is not None:
                w._elapsed_steps += 1
                self._elapsed[i] = w._elapsed_steps
        truncated = self._elapsed >= self._limits
        self._observe(slice(None), obs_out)
        kind, v4 = self._kind, self._version == 4
        qpos = self._qpos
        if kind == "pendulum":  # terminated on the float64 observation [qpos, qvel]
            finite = np.isfinite(qpos).all(axis=1) & np.isfinite(self._qvel).all(axis=1)
            terminated = ~finite | (np.abs(qpos[:, 1]) > 0.2)
            # v4: reward 1.0 every step; v5: int(not terminated)
            reward = np.ones(len(qpos)) if v4 else (~terminated).astype(np.float64)
            return reward, terminated, truncated
        sq = np.square(actions)
        if kind == "reacher":
            # v4: -norm + -sum(a^2); v5: -norm * w_dist + -sum(a^2) * w_control (sum in float32)
            if v4:
                return -self._norms + -_row_sums(sq), self._never, truncated
            dist = -self._norms * self._dist_weight
            return dist + -_row_sums(sq) * self._control_weight, self._never, truncated
        # the env's reward, op for op: (x_after - x_before) / dt, weight * v, then a float32
        # control cost (python float * float32 stays float32) subtracted in float64
        velocity = (self._x_after - self._x_before) / self._dt
        ctrl_cost = self._ctrl_weight * _row_sums(sq)
        if kind == "cheetah":
            return self._forward_weight * velocity - ctrl_cost, self._never, truncated
        if kind == "ant":
            forward = velocity if v4 else velocity * self._forward_weight
            z = qpos[:, 2]
            healthy = (np.isfinite(qpos).all(axis=1) & np.isfinite(self._qvel).all(axis=1)
                       & (self._z_range[0] <= z) & (z <= self._z_range[1]))
        else:
            forward = self._forward_weight * velocity
            z, angle = qpos[:, 1], qpos[:, 2]
            healthy = ((self._z_range[0] < z) & (z < self._z_range[1])
                       & (self._angle_range[0] < angle) & (angle < self._angle_range[1]))
            if kind == "hopper":
                lo, hi = self._state_range
                state = np.concatenate((qpos[:, 2:], self._qvel), axis=1)
                healthy &= np.all((lo < state) & (state < hi), axis=1)
        # v4 pays the healthy reward on every step when it terminates on falling (the last too)
        paid = healthy | bool(self._terminate) if v4 else healthy
        costs = ctrl_cost
        if kind == "ant" and (self._contact or not v4):  # v5 always pays for contact forces
            lo, hi = self._force_range
            forces = np.clip(self._cfrc, lo, hi).reshape(len(qpos), -1)
            costs = ctrl_cost + self._contact_weight * _row_sums(np.square(forces))
        reward = (forward + paid * self._healthy_reward) - costs
        terminated = ~healthy & bool(self._terminate)
        return reward, terminated, truncated

    def perturb(self, rows: np.ndarray, index: np.ndarray | None, noise: np.ndarray,
                obs_out: np.ndarray) -> None:
        """:func:`~torchrl_tg.envs.noise.perturb_velocity` for the envs ``rows``, after :meth:`step`.

        Adds ``noise`` (float32 ``[len(rows), D]``) to the velocities ``index`` of the state
        :meth:`step` left (in float64, as ``perturb_velocity`` does), writes them back to
        ``data.qvel`` and writes the observations into ``obs_out[rows]`` (``obs_out`` is
        ``[n, obs_dim]``). Valid for :class:`~torchrl_tg.envs.MujocoAdapter` without ``forward``:
        nothing but ``data.qvel`` changes (contact forces and body positions keep their values).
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
