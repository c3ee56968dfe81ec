"""Simulator adapters: read and write the velocity part of a simulator's state.

:class:`~torchrl_tg.envs.NoisyVelocity` perturbs the *simulator* (not the observation), so it needs
to reach into whatever integrates the dynamics. A :class:`SimulatorAdapter` hides that: it exposes
the simulator's velocity vector, lets it be written back, and re-reads the observation of the
current state. Adapters are looked up in a registry keyed by gymnasium env id (or by a class), so
supporting a new simulator is one :func:`register_simulator` call.

Built-in entries (all with the envs' default constructor arguments):

======================  ==========  =================  ==============================  ========
env id                  velocity    default indices    velocity ``i`` in observation   clipped
======================  ==========  =================  ==============================  ========
``Hopper-v5``           qvel (6)    all 6              ``obs[5 + i]``                   +-10
``Walker2d-v5``         qvel (9)    all 9              ``obs[8 + i]``                   +-10
``HalfCheetah-v5``      qvel (9)    all 9              ``obs[8 + i]``                   no
``Ant-v5``              qvel (14)   all 14             ``obs[13 + i]``                  no
``InvertedPendulum-v5`` qvel (2)    all 2              ``obs[2 + i]``                   no
``Reacher-v5``          qvel (4)    ``(0, 1)``         ``obs[6 + i]`` for i < 2         no
``Hopper-v4``           qvel (6)    all 6              ``obs[5 + i]``                   +-10
``Walker2d-v4``         qvel (9)    all 9              ``obs[8 + i]``                   +-10
``HalfCheetah-v4``      qvel (9)    all 9              ``obs[8 + i]``                   no
``Ant-v4``              qvel (14)   all 14             ``obs[13 + i]``                  no
``InvertedPendulum-v4`` qvel (2)    all 2              ``obs[2 + i]``                   no
``Reacher-v4``          qvel (4)    ``(0, 1)``         ``obs[6 + i]`` for i < 2         no
``CartPole-v1``         state (4)   ``(1, 3)``         ``obs[i]``                       no
======================  ==========  =================  ==============================  ========

Notes on the table:

- The v4 tasks (the thesis's) observe ``qpos``/``qvel`` as their v5 successors do, so their rows
  match; Ant-v4's default observation is 27 entries (no contact forces, ``use_contact_forces=False``),
  Ant-v5's 105 (contact forces after ``qvel``), Reacher-v4's is 11 (a 3-D fingertip - target) and
  Reacher-v5's 10. gymnasium 1.x makes the v4 envs with a ``DeprecationWarning``.
- MuJoCo indices refer to ``data.qvel`` (``model.nv`` entries); the free joint of Ant contributes 6
  entries (linear then angular velocity of the torso). The observation offsets are computed from
  the env instance, so ``exclude_current_positions_from_observation=False`` is handled.
- Hopper and Walker2d observe ``clip(qvel, -10, 10)``: the noise is written unclipped into
  ``qvel``, so where ``|qvel| ~ 10`` the observation difference is smaller than the noise.
  :attr:`SimulatorAdapter.observation_clip` reports the bounds.
- The write is ``data.qvel[:] = qvel + noise``, without the ``mj_forward`` that
  ``env.unwrapped.set_state`` adds. The dynamics are identical (``mj_step`` recomputes every
  derived quantity from ``qpos``/``qvel``; checked bitwise on all six envs), and gymnasium's own
  derived observations already lag by one substep (Ant's contact forces ``cfrc_ext``, Reacher's
  ``xpos``-based fingertip vector come from the start of the last substep), so without
  ``mj_forward`` the perturbed observation differs from the nominal one *only* in the velocity
  entries, and Ant's torso-``xpos`` based reward is computed as in the unperturbed env. With
  ``mj_forward`` those entries would jump to freshly computed values on perturbed steps only.
  ``MujocoAdapter(forward=True)`` restores ``set_state`` semantics.
- Reacher's ``qvel[2:]`` are the target's slide joints (undamped, not observed): perturbing them
  makes the target drift, so the default perturbs the two arm joints only.
- CartPole's "velocity vector" is the whole ``state = (x, x_dot, theta, theta_dot)``; the default
  indices select ``x_dot`` and ``theta_dot``.

Adding a simulator
------------------
Write an adapter (any object with ``velocity_size``, ``get_velocity``, ``set_velocity`` and
``observe``; subclass :class:`SimulatorAdapter` to inherit the optional attributes) and register a
factory that builds it from the gymnasium env (or from the TorchRL env, for a class key)::

    register_simulator("MyEnv-v0", MyAdapter, velocity_indices=(2, 3))

Registration must happen at import time of a module that the env factory imports, so that
``ParallelEnv`` workers (started with ``spawn``) see it too. Any MuJoCo gymnasium env not in the
table works without registration when ``velocity_indices`` is passed explicitly (generic
:class:`MujocoAdapter`). A custom :class:`~torchrl.envs.EnvBase` can also expose a
``simulator_adapter()`` method instead of being registered.

Examples:
    >>> import gymnasium as gym
    >>> from torchrl_tg.envs.simulators import find_simulator
    >>> adapter, default_indices = find_simulator(gym.make("CartPole-v1"))
    >>> default_indices
    (1, 3)
    >>> adapter.velocity_observation_indices
    (0, 1, 2, 3)
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "CartPoleAdapter",
    "MujocoAdapter",
    "SimulatorAdapter",
    "SimulatorEntry",
    "SimulatorProtocol",
    "find_simulator",
    "register_simulator",
    "registered_simulators",
    "unregister_simulator",
    "velocity_observation_indices",
]


@runtime_checkable
class SimulatorProtocol(Protocol):
    """What :class:`~torchrl_tg.envs.NoisyVelocity` needs from a simulator.

    ``*B`` is the simulator's batch shape (``()`` for a single gymnasium env).
    """

    velocity_size: int

    def get_velocity(self) -> np.ndarray:
        """The velocity vector, ``[*B, velocity_size]`` (a view or a copy; it is not kept)."""
        ...

    def set_velocity(self, velocity: np.ndarray) -> None:
        """Writes ``velocity`` (``[*B, velocity_size]``) and makes derived quantities consistent."""
        ...

    def observe(self) -> np.ndarray:
        """The observation of the current state, ``[*B, obs_dim]``: a new array (not copied)."""
        ...


class SimulatorAdapter:
    """Base class for adapters, with the optional metadata used by tests and diagnostics.

    Subclasses implement :meth:`get_velocity`, :meth:`set_velocity`, :meth:`observe` and set
    :attr:`velocity_size`.

    Attributes:
        velocity_size (int): length of the velocity vector.
        velocity_observation_indices (tuple[int | None, ...] | None): for each velocity entry, the
            observation index that carries it (``None`` if it is not observed); ``None`` when
            unknown.
        observation_clip (tuple[float, float] | None): bounds the env clips observed velocities
            to, or ``None``.
    """

    velocity_size: int
    velocity_observation_indices: tuple[int | None, ...] | None = None
    observation_clip: tuple[float, float] | None = None

    def get_velocity(self) -> np.ndarray:
        raise NotImplementedError

    def set_velocity(self, velocity: np.ndarray) -> None:
        raise NotImplementedError

    def observe(self) -> np.ndarray:
        raise NotImplementedError


class MujocoAdapter(SimulatorAdapter):
    """Adapter for gymnasium MuJoCo envs: the velocity vector is ``data.qvel``.

    :meth:`set_velocity` writes ``data.qvel`` in place. With ``forward=True`` it then does what
    ``env.unwrapped.set_state(qpos, qvel)`` does (``mj_forward``), plus ``mj_rnePostConstraint`` as
    the env does after each step, so velocity-dependent derived quantities (contact forces,
    ``cvel``, sensors) are recomputed at the perturbed state. With ``forward=False`` (default) they
    keep the values of the unperturbed step, i.e. the one-substep lag gymnasium observations
    already have; the dynamics are identical either way (``mj_step`` recomputes everything from
    ``qpos``/``qvel``), and ``False`` is cheaper (``mj_forward`` runs the contact solver: up to a
    quarter of a Hopper step). :meth:`observe` is the env's ``_get_obs()``.

    Args:
        env: a gymnasium MuJoCo env (wrapped or not).

    Keyword Args:
        forward (bool): recompute derived quantities after the write. Defaults to ``False``.
        obs_velocity_offset (int, optional): observation index of ``qvel[0]``; velocities are then
            assumed contiguous. ``None`` (default) leaves the mapping unknown.
        observed (int, optional): how many leading ``qvel`` entries are observed (default: all).
        observation_clip (tuple[float, float], optional): clip bounds of observed velocities.
    """

    def __init__(
        self,
        env: Any,
        *,
        forward: bool = False,
        obs_velocity_offset: int | None = None,
        observed: int | None = None,
        observation_clip: tuple[float, float] | None = None,
    ) -> None:
        import mujoco

        self._env = env.unwrapped
        self._model = self._env.model
        self._data = self._env.data
        self._mj_forward = mujoco.mj_forward
        self._mj_rne_post = mujoco.mj_rnePostConstraint
        self.velocity_size = int(self._model.nv)
        self.forward = forward
        self.observation_clip = observation_clip
        if obs_velocity_offset is not None:
            n_obs = self.velocity_size if observed is None else observed
            self.velocity_observation_indices = tuple(
                obs_velocity_offset + i if i < n_obs else None for i in range(self.velocity_size)
            )

    def get_velocity(self) -> np.ndarray:
        return self._data.qvel

    def set_velocity(self, velocity: np.ndarray) -> None:
        self._data.qvel[:] = velocity
        if self.forward:
            self._mj_forward(self._model, self._data)
            self._mj_rne_post(self._model, self._data)

    def observe(self) -> np.ndarray:
        return self._env._get_obs()


class CartPoleAdapter(SimulatorAdapter):
    """Adapter for gymnasium's ``CartPole``: the velocity vector is ``state`` (4 entries).

    ``state = (x, x_dot, theta, theta_dot)`` and the observation is ``state`` as float32, so
    velocity ``i`` is observation ``i``; pass indices ``(1, 3)`` to perturb velocities only.

    Args:
        env: a gymnasium CartPole env (wrapped or not).
    """

    velocity_size = 4
    velocity_observation_indices = (0, 1, 2, 3)

    def __init__(self, env: Any) -> None:
        self._env = env.unwrapped

    def get_velocity(self) -> np.ndarray:
        return np.asarray(self._env.state, dtype=np.float64)

    def set_velocity(self, velocity: np.ndarray) -> None:
        self._env.state = np.array(velocity, dtype=np.float64)

    def observe(self) -> np.ndarray:
        return np.asarray(self._env.state, dtype=np.float32)


@dataclass(frozen=True)
class SimulatorEntry:
    """A registry entry.

    Attributes:
        factory: builds the adapter from the gymnasium env (string keys) or from the matched
            object (class keys).
        velocity_indices: default indices into the adapter's velocity vector, or ``None`` for
            "all of it".
    """

    factory: Callable[[Any], SimulatorProtocol]
    velocity_indices: tuple[int, ...] | None = None


_REGISTRY: dict[str | type, SimulatorEntry] = {}


def register_simulator(
    key: str | type,
    factory: Callable[[Any], SimulatorProtocol],
    *,
    velocity_indices: Sequence[int] | None = None,
    overwrite: bool = False,
) -> None:
    """Registers a simulator adapter factory.

    Args:
        key: a gymnasium env id (``"Hopper-v5"``), or a class: a gymnasium env class (matched
            against ``env.unwrapped``) or a TorchRL :class:`~torchrl.envs.EnvBase` subclass
            (matched against the transformed env's base env, which is passed to ``factory``).
        factory: callable returning a :class:`SimulatorProtocol` object.

    Keyword Args:
        velocity_indices (sequence of int, optional): default indices to perturb; ``None`` means
            the whole velocity vector.
        overwrite (bool): replace an existing entry instead of raising. Defaults to ``False``.

    Raises:
        ValueError: ``key`` is already registered and ``overwrite`` is False.

    Examples:
        >>> import gymnasium as gym
        >>> from torchrl_tg.envs.simulators import (
        ...     CartPoleAdapter, find_simulator, register_simulator, unregister_simulator)
        >>> register_simulator("MyCartPole-v0", CartPoleAdapter, velocity_indices=[3])
        >>> gym.register("MyCartPole-v0", "gymnasium.envs.classic_control:CartPoleEnv")
        >>> find_simulator(gym.make("MyCartPole-v0"))[1]
        (3,)
        >>> unregister_simulator("MyCartPole-v0")
    """
    if key in _REGISTRY and not overwrite:
        raise ValueError(f"A simulator is already registered for {key!r}; pass overwrite=True.")
    indices = None if velocity_indices is None else tuple(int(i) for i in velocity_indices)
    _REGISTRY[key] = SimulatorEntry(factory=factory, velocity_indices=indices)


def unregister_simulator(key: str | type) -> None:
    """Removes a registry entry (no error if absent)."""
    _REGISTRY.pop(key, None)


def registered_simulators() -> list[str | type]:
    """The registered keys."""
    return list(_REGISTRY)


def _lookup(obj: Any, env_id: str | None) -> SimulatorEntry | None:
    if env_id is not None and env_id in _REGISTRY:
        return _REGISTRY[env_id]
    for cls in type(obj).__mro__:
        if cls in _REGISTRY:
            return _REGISTRY[cls]
    return None


def _is_mujoco_env(unwrapped: Any) -> bool:
    if importlib.util.find_spec("mujoco") is None:
        return False
    try:
        from gymnasium.envs.mujoco import MujocoEnv
    except Exception:  # pragma: no cover - gymnasium without mujoco extras
        return False
    return isinstance(unwrapped, MujocoEnv)


def _unregistered_error(name: str) -> ValueError:
    return ValueError(
        f"NoisyVelocity has no simulator entry for env {name!r}, so it does not know which "
        "velocities to perturb. Pass velocity_indices=[...] (MuJoCo envs then use the generic "
        "MujocoAdapter), or register an adapter with "
        f"torchrl_tg.envs.register_simulator({name!r}, factory, velocity_indices=(...)); "
        "see the torchrl_tg.envs.simulators docstring."
    )


def find_simulator(
    env: Any, velocity_indices: Sequence[int] | None = None
) -> tuple[SimulatorProtocol, tuple[int, ...]]:
    """Builds the adapter for ``env`` and resolves the velocity indices.

    Resolution order: a ``simulator_adapter()`` method on ``env``; the registry (gymnasium env id,
    then classes along the MRO of ``env.unwrapped`` / ``env``); a generic :class:`MujocoAdapter`
    for any MuJoCo env when ``velocity_indices`` is given.

    Args:
        env: a gymnasium env, or a TorchRL env exposing ``simulator_adapter()`` or registered by
            class.
        velocity_indices: indices into the velocity vector; ``None`` takes the registry default.

    Returns:
        ``(adapter, indices)``.

    Raises:
        ValueError: no adapter can be found, an index is out of range or repeated.
    """
    unwrapped = getattr(env, "unwrapped", env)
    spec = getattr(env, "spec", None)
    env_id = getattr(spec, "id", None) if spec is not None else None
    name = env_id or type(unwrapped).__name__
    default = None
    if callable(getattr(env, "simulator_adapter", None)):
        adapter = env.simulator_adapter()
        default = getattr(adapter, "default_velocity_indices", None)
    else:
        entry = _lookup(unwrapped, env_id) or _lookup(env, None)
        if entry is not None:
            adapter = entry.factory(env)
            default = entry.velocity_indices
        elif velocity_indices is not None and _is_mujoco_env(unwrapped):
            adapter = MujocoAdapter(env)
        else:
            raise _unregistered_error(name)
    if not isinstance(adapter, SimulatorProtocol):
        raise TypeError(
            f"The simulator adapter for {name!r} ({type(adapter).__name__}) must define "
            "velocity_size, get_velocity(), set_velocity() and observe()."
        )
    size = int(adapter.velocity_size)
    if velocity_indices is None:
        velocity_indices = range(size) if default is None else default
    indices = tuple(int(i) for i in velocity_indices)
    if not indices:
        raise ValueError("velocity_indices must not be empty.")
    if len(set(indices)) != len(indices) or any(not 0 <= i < size for i in indices):
        raise ValueError(
            f"velocity_indices={indices} must be distinct indices in [0, {size}) for {name!r} "
            f"(its velocity vector has {size} entries)."
        )
    return adapter, indices


def velocity_observation_indices(
    adapter: SimulatorProtocol, velocity_indices: Sequence[int]
) -> tuple[int | None, ...]:
    """Observation index carrying each of ``velocity_indices`` (``None``: not observed).

    Args:
        adapter: the simulator adapter (e.g. ``transform.adapter`` of a
            :class:`~torchrl_tg.envs.NoisyVelocity`).
        velocity_indices: indices into the adapter's velocity vector.

    Raises:
        ValueError: the adapter does not declare ``velocity_observation_indices``.

    Examples:
        >>> import gymnasium as gym
        >>> from torchrl_tg.envs.simulators import find_simulator, velocity_observation_indices
        >>> adapter, idx = find_simulator(gym.make("Hopper-v5"))
        >>> velocity_observation_indices(adapter, idx)
        (5, 6, 7, 8, 9, 10)
        >>> adapter.observation_clip
        (-10.0, 10.0)
    """
    table = getattr(adapter, "velocity_observation_indices", None)
    if table is None:
        raise ValueError(f"{type(adapter).__name__} does not declare velocity_observation_indices.")
    return tuple(table[i] for i in velocity_indices)


def _mujoco_factory(
    positions_excluded: int,
    *,
    observed: int | None = None,
    clip: tuple[float, float] | None = None,
    fixed_offset: int | None = None,
) -> Callable[[Any], MujocoAdapter]:
    """Factory for MuJoCo envs observing ``[qpos[k:], qvel, ...]`` (``k`` excluded positions)."""

    def factory(env: Any) -> MujocoAdapter:
        u = env.unwrapped
        if fixed_offset is not None:
            offset = fixed_offset
        else:
            excluded = getattr(u, "_exclude_current_positions_from_observation", True)
            offset = int(u.model.nq) - (positions_excluded if excluded else 0)
        return MujocoAdapter(
            env,
            obs_velocity_offset=offset,
            observed=observed,
            observation_clip=clip,
        )

    return factory


def _register_builtins() -> None:
    clip = (-10.0, 10.0)
    # v4 (the thesis's tasks) and v5 observe qpos and qvel alike: one table for both versions
    # (v4's Ant observes no contact forces by default, v5's appends them after qvel)
    for version in ("v4", "v5"):
        register_simulator(f"Hopper-{version}", _mujoco_factory(1, clip=clip))
        register_simulator(f"Walker2d-{version}", _mujoco_factory(1, clip=clip))
        register_simulator(f"HalfCheetah-{version}", _mujoco_factory(1))
        register_simulator(f"Ant-{version}", _mujoco_factory(2))
        register_simulator(f"InvertedPendulum-{version}", _mujoco_factory(0))
        # obs = cos(q[:2]), sin(q[:2]), qpos[2:], qvel[:2], fingertip - target: qvel[:2] at 6, 7
        # (v4's fingertip - target has 3 entries, v5's 2).
        register_simulator(
            f"Reacher-{version}",
            _mujoco_factory(0, observed=2, fixed_offset=6),
            velocity_indices=(0, 1),
        )
    register_simulator("CartPole-v1", CartPoleAdapter, velocity_indices=(1, 3))


_register_builtins()
