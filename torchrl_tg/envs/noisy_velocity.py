"""NoisyVelocity: transition noise written into a simulator's velocities.

Thesis section 4.2 ("Stochastic Transition") makes deterministic simulators stochastic by adding
small Gaussian noise to the velocity part of the state after each step (DR-G), or uniform noise on
``[-sqrt(3) std, sqrt(3) std]`` (DR-U, 0.0173 for std 0.01). The environment returns the next state
both with and without noise, so that the noise actually applied can be recovered.

Keys written (``transform.out_keys``, in this order; see ``docs/CONTRACTS.md``):

- ``("next", "observation")``: observation of the perturbed state, re-read from the simulator.
- ``("next", "nominal_observation")``: observation the unperturbed step produced.
- ``("next", "transition_noise")``: the noise xi_t applied, ``[*B, D]`` float32.

On reset, ``nominal_observation`` equals ``observation`` and ``transition_noise`` is zero. The draw
and the write into the simulator are those of :mod:`torchrl_tg.envs.noise`, shared with
:class:`~torchrl_tg.collectors.VectorCollector`.

Seeding: TorchRL's ``set_seed`` seeds the base env only and transforms have no seeding hook, so
``NoisyVelocity`` listens to its base env's seeding. Built with ``seed=None``, its generator is
reseeded with ``s`` whenever the env is seeded with ``s``: ``env.set_seed(s)`` on the
``TransformedEnv`` (equivalent to ``NoisyVelocity(seed=s)``), or on a ``SerialEnv`` /
``ParallelEnv`` of such envs, whose workers receive distinct seeds from TorchRL's seed chain, hence
distinct, reproducible noise streams. Built with an explicit ``seed``, the stream is fixed by that
seed and ``env.set_seed`` leaves it alone (give each worker its own seed then: one seed in a
shared factory makes every worker draw the same noise).

Terminal steps: on a step whose ``done`` is set (terminated or truncated) no noise is applied and
``transition_noise`` is zero, so ``observation == nominal_observation``. The terminal flag and
reward were computed on the nominal state (perturbing it could make a "fallen" Hopper look
healthy), nothing is ever simulated from it, and with envs that reset inside ``step`` the
simulator already holds the next episode's initial state, which must not be perturbed. The zero on
those steps is not a draw from the noise distribution: ratio-weighted estimators must mask done
steps (their transition leaves the MDP anyway).

Adding a simulator: see :mod:`torchrl_tg.envs.simulators` (:func:`register_simulator`).
"""

from __future__ import annotations

import warnings
import weakref
from collections.abc import Sequence
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv
from torchrl.envs.batched_envs import BatchedEnvBase

from torchrl_tg.envs.noise import (
    NOISE_DTYPE,
    NoiseSource,
    check_noise_config,
    check_noise_source,
    draw_velocity_noise,
    make_kl_ball,
    noise_from_source,
    noise_scales,
    noise_source_assignment_error,
    perturb_velocity,
    velocity_index,
)
from torchrl_tg.envs.simulators import SimulatorProtocol, find_simulator

__all__ = ["NoisyVelocity", "NoiseSource", "find_noisy_velocity"]

#: the live transforms built with a fixed seed (to warn when two workers share one, see _env_seeded)
_FIXED_SEED_TRANSFORMS: weakref.WeakSet = weakref.WeakSet()

_F32 = NOISE_DTYPE  # transition_noise dtype, whatever torch's default dtype is


def _batched_env_error(env: EnvBase) -> ValueError:
    return ValueError(
        f"NoisyVelocity cannot sit above a batched env ({type(env).__name__}): it perturbs one "
        "simulator, so put it inside each worker: "
        f"{type(env).__name__}(n, lambda: TransformedEnv(GymEnv(...), NoisyVelocity(...))) and "
        "seed the batched env with set_seed (each worker then gets its own noise stream)."
    )


class _SeedRelay:
    """Stands in for a base env's ``_set_seed`` (on the instance): seeds the env, then its noise.

    TorchRL's ``TransformedEnv.set_seed`` seeds the base env only, and transforms have no seeding
    hook; batched envs call ``set_seed`` on each worker's env with the seed chain's next value. The
    relay passes each seed on to the :class:`NoisyVelocity` transforms attached to the env.
    """

    def __init__(self, env: EnvBase, inner: Any = None) -> None:
        self.env = env
        self.inner = inner  # an instance-level _set_seed that was there before, if any
        self.listeners: weakref.WeakSet = weakref.WeakSet()

    def __call__(self, seed: int | None) -> Any:
        if self.inner is not None:
            out = self.inner(seed)
        else:
            out = type(self.env)._set_seed(self.env, seed)
        for transform in list(self.listeners):
            transform._env_seeded(seed)
        return out

    # copies (deepcopy, pickle) start without listeners: each copied NoisyVelocity re-registers
    # itself in its __setstate__
    def __getstate__(self) -> dict[str, Any]:
        return {"env": self.env, "inner": self.inner}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.env = state["env"]
        self.inner = state["inner"]
        self.listeners = weakref.WeakSet()


class NoisyVelocity(Transform):
    """Adds transition noise to the simulator's velocities after every step.

    Thesis section 4.2: noise of standard deviation ``std`` is added to the velocity entries of the
    simulator state (MuJoCo ``qvel``, CartPole ``x_dot``/``theta_dot``) after the base env's step,
    so the next step starts from the perturbed state. Place it directly after the base env (before
    any transform that rewrites the observation); it reads and writes the simulator through a
    :class:`~torchrl_tg.envs.simulators.SimulatorProtocol` adapter found from the base env
    (``GymEnv``/``GymWrapper``: by gym env id; other envs: a ``simulator_adapter()`` method or a
    class registered with :func:`~torchrl_tg.envs.register_simulator`).

    Args:
        std (float): standard deviation of the noise (of the nominal Gaussian for ``kl_ball``); ``>= 0``.
        distribution (str): ``"gaussian"`` (DR-G), ``"uniform"`` on ``[-sqrt(3) std, sqrt(3) std]``
            (DR-U), ``"kl_ball"`` (DR over TG's uncertainty set: each episode's noise from a random
            sigma-point kernel at KL ``kl_radius`` from the Gaussian, drawn on every reset; see
            :mod:`torchrl_tg.envs.kl_ball`), or ``"none"`` (no noise, keys still written).
            Defaults to ``"gaussian"``.
        velocity_indices (sequence of int, optional): indices into the adapter's velocity vector
            (MuJoCo: ``qvel``; CartPole: ``state``). Defaults to the registry entry of the env.

    Keyword Args:
        seed (int, optional): seed of the transform's own ``torch.Generator``, which
            ``env.set_seed`` then does not change. ``None`` (default): seeded from OS entropy
            until the env is seeded, then by every ``env.set_seed(s)`` with ``s`` (see the module
            docstring; batched-env workers get distinct streams).
        noise_source (callable, optional): ``fn(tensordict) -> Tensor[*B, D]`` that replaces the
            nominal draw (``tensordict`` is the step input: root ``"observation"``, ``"action"``).
            Used even with ``distribution="none"``; with ``"kl_ball"`` the episode's kernel is
            still drawn on reset (the generator's stream does not depend on the source).
        kl_radius (float): ``kl_ball`` only: the KL of each episode's kernel to the nominal noise,
            nats per step summed over the velocity dims (TG's ``adversary.kl_target``). Defaults
            to ``0.1``.
        num_sigma_points (int): ``kl_ball`` only: cells per velocity dim (odd, >= 3). Defaults to 9.
        observation_key (NestedKey): observation entry. Defaults to ``"observation"``.
        nominal_observation_key (NestedKey): Defaults to ``"nominal_observation"``.
        noise_key (NestedKey): Defaults to ``"transition_noise"``.
        done_key (NestedKey): entry that marks terminal steps (no noise). Defaults to ``"done"``.

    Raises:
        ValueError: at construction, a negative or non-finite ``std``, an unknown
            ``distribution``, empty ``velocity_indices`` or a non-callable ``noise_source``; when
            attached above a batched env (``TransformedEnv(SerialEnv(...), NoisyVelocity(...))``:
            put it inside each worker instead); when
            TorchRL first builds the env's specs (lazily: first ``reset``, ``step`` or spec access,
            e.g. in ``check_env_specs`` or a collector's constructor), an env without a simulator
            entry and no ``velocity_indices``, out-of-range indices, or a preceding transform that
            rewrites the observation; at a step, a ``noise_source`` output of the wrong shape,
            or a ``noise_source`` that fails on a float64 observation (the message says to add
            ``DoubleToFloat()`` after this transform).
        AttributeError: assigning ``transform.noise_source = fn``; call :meth:`set_noise_source`.

    The generator state is part of ``state_dict()`` (``get_extra_state``), so a checkpointed env
    resumes the same noise stream; ``std`` is a buffer.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_tg.envs import NoisyVelocity
        >>> env = TransformedEnv(GymEnv("Hopper-v5"), NoisyVelocity(std=0.01, seed=0))
        >>> env.transform.out_keys
        ['observation', 'nominal_observation', 'transition_noise']
        >>> check_env_specs(env)
        >>> td = env.rollout(3)
        >>> td["next", "transition_noise"].shape
        torch.Size([3, 6])
        >>> diff = td["next", "observation"] - td["next", "nominal_observation"]
        >>> torch.allclose(diff[:, 5:].float(), td["next", "transition_noise"], atol=1e-6)
        True
        >>> bool((diff[:, :5] == 0).all())
        True
    """

    def __init__(
        self,
        std: float,
        distribution: Literal["gaussian", "uniform", "none"] = "gaussian",
        velocity_indices: Sequence[int] | None = None,
        *,
        seed: int | None = None,
        noise_source: NoiseSource | None = None,
        kl_radius: float = 0.1,
        num_sigma_points: int = 9,
        observation_key: NestedKey = "observation",
        nominal_observation_key: NestedKey = "nominal_observation",
        noise_key: NestedKey = "transition_noise",
        done_key: NestedKey = "done",
    ) -> None:
        std = check_noise_config(std, distribution, owner="NoisyVelocity")
        kl_ball = make_kl_ball(std, distribution, kl_radius=kl_radius, num_sigma_points=num_sigma_points,
                               owner="NoisyVelocity")
        if velocity_indices is not None:
            velocity_indices = tuple(int(i) for i in velocity_indices)
            if not velocity_indices:
                raise ValueError("NoisyVelocity: velocity_indices must not be empty.")
        check_noise_source(noise_source, owner="NoisyVelocity", std=std)
        super().__init__(
            in_keys=[], out_keys=[observation_key, nominal_observation_key, noise_key]
        )
        self.distribution = distribution
        std_t, half_width = noise_scales(std)
        self.register_buffer("std", std_t)
        # uniform on [-a, a] with a = sqrt(3) std has standard deviation std
        self.register_buffer("uniform_half_width", half_width)
        self._requested_indices = velocity_indices
        self.observation_key = observation_key
        self.nominal_observation_key = nominal_observation_key
        self.noise_key = noise_key
        self.done_key = done_key
        self.__dict__["_noise_source"] = noise_source
        self.__dict__["_seed_relay"] = None
        #: kl_ball's KLBall (None for the other distributions) and the current episode's kernel
        #: logits ``[*B, D, K]`` (drawn on reset)
        self.__dict__["kl_ball"] = kl_ball
        self.__dict__["_kernel_logits"] = None
        self._generator = torch.Generator()
        self.set_seed(seed)
        self._clear_cache()

    # ------------------------------------------------------------------ configuration
    def set_seed(self, seed: int | None) -> None:
        """Reseeds the noise generator and decides whether ``env.set_seed`` reaches it.

        An ``int`` fixes the stream (:attr:`follows_env_seed` becomes ``False``: the env's
        ``set_seed`` then leaves the generator alone). ``None`` reseeds it from OS entropy and
        lets the env's ``set_seed`` reseed it from then on (:attr:`follows_env_seed` is ``True``).
        """
        if seed is None:
            self._generator.seed()
            _FIXED_SEED_TRANSFORMS.discard(self)
        else:
            self._generator.manual_seed(int(seed))
            _FIXED_SEED_TRANSFORMS.add(self)
        self.__dict__["_follows_env_seed"] = seed is None
        self.__dict__["_own_seed"] = None if seed is None else int(seed)
        self.__dict__["_env_seed"] = None

    @property
    def follows_env_seed(self) -> bool:
        """Whether ``set_seed`` on the env (or on a batched env of it) reseeds the noise."""
        return self.__dict__["_follows_env_seed"]

    def _env_seeded(self, seed: int | None) -> None:
        """Called when the base env is seeded (``env.set_seed``): seeds the noise the same way.

        With a fixed ``seed`` the noise is left alone; if another live transform has the same fixed
        seed while its env was seeded differently (the workers of a ``SerialEnv`` built from one
        factory with ``NoisyVelocity(seed=s)``), the two draw the same noise: warned once.
        """
        if not self.__dict__["_follows_env_seed"]:
            self.__dict__["_env_seed"] = seed
            own = self.__dict__["_own_seed"]
            twins = [t for t in list(_FIXED_SEED_TRANSFORMS) if t is not self
                     and t.__dict__.get("_own_seed") == own and t.__dict__.get("_env_seed") not in (None, seed)]
            if seed is not None and twins and not self.__dict__.get("_warned_twins", False):
                self.__dict__["_warned_twins"] = True
                warnings.warn(
                    f"NoisyVelocity(seed={own}) is in envs seeded differently ({twins[0].__dict__['_env_seed']} "
                    f"and {seed}) but draws the same noise stream as another NoisyVelocity(seed={own}): "
                    "workers of a batched env built from one factory with a fixed seed all draw the same "
                    "noise. Build it with seed=None (the batched env's set_seed then gives each worker its "
                    "own stream) or with one seed per worker.",
                    UserWarning,
                    stacklevel=3,
                )
            return
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(seed))

    @property
    def noise_source(self) -> NoiseSource | None:
        """The callable replacing the nominal draw, or ``None``; change it with :meth:`set_noise_source`."""
        return self.__dict__["_noise_source"]

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "noise_source":
            # nn.Module would silently register a module value as a submodule and leave the
            # noise source unchanged
            raise noise_source_assignment_error(
                "NoisyVelocity", name="transform", signature="fn(tensordict) -> Tensor[*B, D]"
            )
        super().__setattr__(name, value)

    def set_noise_source(self, fn: NoiseSource | None) -> None:
        """Sets (or, with ``None``, removes) the callable that replaces the nominal draw.

        The callable is kept as a plain reference, never registered as a submodule, so an
        adversary module passed here stays out of this transform's ``state_dict``.
        """
        self.__dict__["_noise_source"] = check_noise_source(fn, owner="NoisyVelocity", std=float(self.std))

    @property
    def kernel_logits(self) -> torch.Tensor | None:
        """``kl_ball``: the current episode's kernel logits ``[*B, D, K]`` (``None`` before a reset)."""
        return self.__dict__["_kernel_logits"]

    def get_extra_state(self) -> dict[str, torch.Tensor]:
        """Generator state (and ``kl_ball``'s current kernel), saved in ``state_dict`` so a
        checkpoint resumes the noise stream mid-episode."""
        state = {"rng_state": self._generator.get_state()}
        if self.__dict__["_kernel_logits"] is not None:
            state["kernel_logits"] = self.__dict__["_kernel_logits"].clone()
        return state

    def set_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        self._generator.set_state(state["rng_state"])
        logits = state.get("kernel_logits")
        self.__dict__["_kernel_logits"] = None if logits is None else logits.clone()

    # ------------------------------------------------------------------ simulator lookup
    def _clear_cache(self) -> None:
        self.__dict__["_adapter"] = None
        self.__dict__["_indices"] = self._requested_indices
        self.__dict__["_index_np"] = None

    def set_container(self, container: Any) -> None:
        super().set_container(container)
        self._clear_cache()
        self._attach_seed_relay()

    def reset_parent(self) -> None:
        super().reset_parent()
        self._clear_cache()
        self._detach_seed_relay()

    def clone(self) -> NoisyVelocity:
        out = super().clone()
        gen = torch.Generator()
        gen.set_state(self._generator.get_state())
        out.__dict__["_generator"] = gen
        out.__dict__["_seed_relay"] = None
        logits = self.__dict__["_kernel_logits"]
        out.__dict__["_kernel_logits"] = None if logits is None else logits.clone()
        out._clear_cache()
        return out

    def _container_env(self) -> EnvBase | None:
        """The env this transform is in (through Compose containers), or ``None`` while unattached."""
        ref = self.__dict__.get("_container")
        node = ref() if ref is not None else None
        while node is not None and not isinstance(node, EnvBase):
            ref = node.__dict__.get("_container")
            node = ref() if ref is not None else None
        return node

    def _attach_seed_relay(self) -> None:
        """Listens to the base env's seeding; refuses a batched base env."""
        self._detach_seed_relay()
        base = self._container_env()
        if base is None:
            return
        while isinstance(base, TransformedEnv):
            base = base.base_env
        if isinstance(base, BatchedEnvBase):
            raise _batched_env_error(base)
        relay = base.__dict__.get("_set_seed")
        if not isinstance(relay, _SeedRelay):
            relay = _SeedRelay(base, relay)
            base.__dict__["_set_seed"] = relay
        relay.listeners.add(self)
        self.__dict__["_seed_relay"] = relay

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        relay = self.__dict__.get("_seed_relay")
        if relay is not None:  # a copy (deepcopy, unpickling) listens to its copied env
            relay.listeners.add(self)

    def _detach_seed_relay(self) -> None:
        relay = self.__dict__.get("_seed_relay")
        if relay is not None:
            relay.listeners.discard(self)
        self.__dict__["_seed_relay"] = None

    def _base_env(self) -> Any:
        parent = self.parent
        if parent is None:
            raise RuntimeError("NoisyVelocity must be attached to a TransformedEnv before use.")
        if isinstance(parent.base_env, BatchedEnvBase):
            raise _batched_env_error(parent.base_env)
        transforms = parent.transform
        transforms = list(transforms) if isinstance(transforms, Compose) else [transforms]
        for t in transforms:
            if self.observation_key in getattr(t, "out_keys", ()):
                raise ValueError(
                    f"NoisyVelocity must come before {type(t).__name__}, which rewrites "
                    f"{self.observation_key!r}: it re-reads the raw observation from the simulator."
                )
        return parent.base_env

    @property
    def adapter(self) -> SimulatorProtocol:
        """The simulator adapter of the base env (resolved on first use)."""
        if self._adapter is None:
            self._resolve()
        return self._adapter

    @property
    def velocity_indices(self) -> tuple[int, ...]:
        """Perturbed indices of the adapter's velocity vector (resolved from the env if needed)."""
        if self._adapter is None:
            self._resolve()
        return self._indices

    def _resolve(self) -> None:
        from torchrl.envs.libs.gym import GymWrapper

        base = self._base_env()
        target = base
        if isinstance(base, GymWrapper):
            target = base._env
            if hasattr(target, "num_envs"):
                raise ValueError(
                    "NoisyVelocity needs a single gym env per TorchRL env; use SerialEnv/ParallelEnv "
                    "of TransformedEnv(GymEnv(...), NoisyVelocity(...)) instead of a vector env."
                )
        adapter, indices = find_simulator(target, self._requested_indices)
        if self.kl_ball is not None:
            self.kl_ball.check_dim(len(indices), owner="NoisyVelocity")
        self.__dict__["_adapter"] = adapter
        self.__dict__["_indices"] = indices
        self.__dict__["_index_np"] = velocity_index(adapter, indices)

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs_spec = observation_spec[self.observation_key]
        observation_spec[self.nominal_observation_key] = obs_spec.clone()
        observation_spec[self.noise_key] = Unbounded(
            shape=(*observation_spec.shape, len(self.velocity_indices)),
            dtype=_F32,
            device=obs_spec.device,
        )
        return observation_spec

    # ------------------------------------------------------------------ hooks
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        obs = tensordict_reset.get(self.observation_key)
        if self.kl_ball is not None:
            self._redraw_kernel(tensordict, obs.shape[:-1])
        tensordict_reset.set(self.nominal_observation_key, obs.clone())
        tensordict_reset.set(
            self.noise_key,
            torch.zeros(
                (*obs.shape[:-1], len(self.velocity_indices)), dtype=_F32, device=obs.device
            ),
        )
        return tensordict_reset

    def _redraw_kernel(self, tensordict: TensorDictBase | None, batch: tuple[int, ...]) -> None:
        """``kl_ball``: a new episode's kernel for every reset entry, from this env's generator.

        A partial reset of a batched base env (``"_reset"`` mask) redraws the masked entries only, in
        index order (one ``[n_reset, D, K]`` draw); the others keep their episodes' kernels.
        """
        shape = (*batch, len(self.velocity_indices))
        logits = self.__dict__["_kernel_logits"]
        mask = tensordict.get("_reset", None) if tensordict is not None and batch else None
        if mask is None or logits is None or tuple(logits.shape[:-1]) != shape:
            self.__dict__["_kernel_logits"] = self.kl_ball.draw_logits(self._generator, shape)
            return
        mask = mask.reshape(batch).cpu()
        logits = logits.clone()
        logits[mask] = self.kl_ball.draw_logits(self._generator, (int(mask.sum()), shape[-1]))
        self.__dict__["_kernel_logits"] = logits

    def _draw(self, tensordict: TensorDictBase, shape: tuple[int, ...]) -> torch.Tensor | None:
        """The noise for this step, or ``None`` when there is none."""
        source = self.__dict__["_noise_source"]
        if source is not None:
            return noise_from_source(
                source, tensordict, shape, owner="NoisyVelocity",
                observation_key=self.observation_key,
            )
        if self.kl_ball is not None:
            logits = self.__dict__["_kernel_logits"]
            if logits is None or tuple(logits.shape[:-1]) != tuple(shape):
                raise RuntimeError(
                    f"NoisyVelocity: distribution='kl_ball' draws from the episode's kernel, drawn on "
                    f"reset; none for a step of shape {tuple(shape)} (reset the env first)."
                )
            return self.kl_ball.kernel(logits).sample(generator=self._generator)
        return draw_velocity_noise(
            self.distribution, self.std, self.uniform_half_width, shape, self._generator
        )

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._adapter is None:
            self._resolve()
        nominal = next_tensordict.get(self.observation_key)
        shape = (*nominal.shape[:-1], len(self._indices))
        noise = self._draw(tensordict, shape)
        done = next_tensordict.get(self.done_key, None)
        any_live = True
        if noise is not None and done is not None and done.any():
            done = done.reshape(shape[:-1])
            noise = noise.masked_fill(done.unsqueeze(-1).cpu(), 0.0)
            any_live = not bool(done.all())
        if noise is None or not any_live:
            next_tensordict.set(self.nominal_observation_key, nominal.clone())
            next_tensordict.set(
                self.noise_key,
                torch.zeros(shape, dtype=_F32, device=nominal.device)
                if noise is None
                else noise.to(nominal.device),
            )
            return next_tensordict
        observed = perturb_velocity(self._adapter, self._index_np, noise.numpy())
        perturbed = torch.as_tensor(observed, dtype=nominal.dtype, device=nominal.device)
        if perturbed.shape != nominal.shape:
            perturbed = perturbed.reshape(nominal.shape)
        next_tensordict.set(self.nominal_observation_key, nominal)
        next_tensordict.set(self.observation_key, perturbed)
        next_tensordict.set(self.noise_key, noise.to(nominal.device))
        return next_tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(std={float(self.std):.6g}, distribution={self.distribution!r}, "
            f"velocity_indices={self._indices}, noise_source={self.noise_source is not None})"
        )


def find_noisy_velocity(env: EnvBase) -> NoisyVelocity | None:
    """The :class:`NoisyVelocity` transform of ``env`` (``None`` if absent).

    Looks through every ``TransformedEnv`` layer of ``env`` and each ``Compose`` of transforms.

    Examples:
        >>> from torchrl.envs import Compose, GymEnv, StepCounter, TransformedEnv
        >>> env = TransformedEnv(GymEnv("CartPole-v1"), Compose(StepCounter(), NoisyVelocity(0.01)))
        >>> float(find_noisy_velocity(env).std), find_noisy_velocity(GymEnv("CartPole-v1"))
        (0.009999999776482582, None)
    """
    while isinstance(env, TransformedEnv):
        transform = env.transform
        parts = list(transform) if hasattr(transform, "__iter__") else [transform]
        for t in parts:
            if isinstance(t, NoisyVelocity):
                return t
        env = env.base_env
    return None
