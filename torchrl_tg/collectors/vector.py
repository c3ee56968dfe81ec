"""VectorCollector: a lean single-process collector over ``num_envs`` gymnasium simulators.

Why this exists instead of TorchRL's ``Collector``
--------------------------------------------------
TorchRL's ``Collector`` over the pipeline of :func:`torchrl_tg.training.factories.make_collector`
(``GymEnv`` + ``NoisyVelocity`` + ``DoubleToFloat`` + ``ClipTransform`` + ``StepCounter`` +
``RewardSum``, ``ProbabilisticActor``) runs at a small fraction of raw ``gymnasium`` stepping. Most
of a step goes to the actor call on a TensorDict, the transform chain and the TensorDict plumbing of
``step_and_maybe_reset``; the simulator is a small part. None of that is maths: it is per-step
Python bookkeeping around ~25 small tensors. The numbers (steps/s, a cProfile split) are in
``docs/results/overheads.md``; this collector's speed is in ``docs/results/throughput.md``.

This collector computes exactly what that pipeline computes, step for step and bit for bit (tested
against TorchRL's ``Collector`` for a fixed seed, with noise and a stochastic policy):

- it steps the gymnasium envs directly (numpy) and writes into preallocated time-major numpy and
  torch buffers, building one TensorDict per batch instead of ~10 per step; ``Hopper-v5``,
  ``Walker2d-v5`` and ``HalfCheetah-v5`` go through
  :class:`~torchrl_tg.envs.batched_step.BatchedMujocoStep` (their ``env.step``'s Python once for
  all envs, same bits), other envs one ``env.step`` each;
- it applies the velocity noise through the same simulator adapters
  (:func:`torchrl_tg.envs.simulators.find_simulator`) and the same draw and write
  (:mod:`torchrl_tg.envs.noise`) as :class:`~torchrl_tg.envs.NoisyVelocity`: one draw of ``D`` values per env and step from the env's own ``torch.Generator``
  (seeded ``seed + i`` like the transform), zero noise and ``observation == nominal_observation`` on
  done steps, an optional ``noise_source(td) -> Tensor[N, D]`` called once per step on the batched
  ``[N]`` step TensorDict (root ``observation``, ``action`` and the policy's outputs); with
  ``kl_ball`` each env's kernel is redrawn from its generator when the env resets, as the
  transform's ``_reset`` does (:mod:`torchrl_tg.envs.kl_ball`);
- it clips continuous actions to the action bounds for the simulator only and stores the unclipped
  sample (``ClipTransform(in_keys_inv=["action"])``, CleanRL's ``ClipAction``);
- it resets finished envs in the same step: ``("next", ...)`` holds the final transition and the
  next root entries the reset observation, ``step_count`` and ``episode_reward`` restart at 0;
- it runs the actor through :class:`~torchrl_tg.collectors.policy.LeanPolicy` (same distribution,
  same random draws, no TensorDict per call).

Batches carry the keys and dtypes of the TorchRL pipeline (see ``docs/CONTRACTS.md``) with batch
shape ``[num_envs, T]``, or ``[T]`` for one env (what TorchRL's ``Collector`` yields for an unbatched
env), so losses, value estimators and ``train.py`` are unchanged.

Checkpoints: :meth:`VectorCollector.state_dict` holds the carried step state, every simulator's
state (MuJoCo ``mj_getState(mjSTATE_INTEGRATION)``, CartPole ``state``), its ``np_random`` and
``TimeLimit`` counters (:func:`torchrl_tg.envs.snapshot.gym_env_state`), the noise generators
(and ``kl_ball``'s current kernel per env) and the trajectory counter; everything is a tensor, number, list or dict, so it loads with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType
from torch import nn

from torchrl_tg.collectors.policy import LeanPolicy
from torchrl_tg.envs.batched_step import BatchedMujocoStep
from torchrl_tg.envs.noise import (
    NoiseSource,
    check_noise_config,
    check_noise_source,
    draw_velocity_noise_rows,
    make_kl_ball,
    noise_from_source,
    noise_scales,
    noise_source_assignment_error,
    perturb_velocity,
    velocity_index,
)
from torchrl_tg.envs.simulators import MujocoAdapter, find_simulator
from torchrl_tg.envs.snapshot import gym_env_state, set_gym_env_state
from torchrl_tg.errors import CheckpointError

__all__ = ["VectorCollector", "torchrl_seed_chain"]

_INTERACTIONS = {
    "random": InteractionType.RANDOM,
    "deterministic": InteractionType.DETERMINISTIC,
    "mode": InteractionType.MODE,
    "mean": InteractionType.MEAN,
}


def torchrl_seed_chain(seed: int, n: int) -> list[int]:
    """The simulator seeds TorchRL gives ``n`` envs of a ``SerialEnv`` seeded with ``seed``.

    ``SerialEnv.set_seed`` seeds env 0 with ``seed`` and env ``i + 1`` with
    ``torchrl._utils.seed_generator(seed_i)`` (private; pinned torchrl 0.14, tested against
    ``make_env`` in ``tests/test_vector_collector.py``).
    """
    from torchrl._utils import seed_generator

    out = [int(seed)]
    for _ in range(n - 1):
        out.append(int(seed_generator(out[-1])))
    return out


class _StepInputs(Mapping):
    """One step's ``[N]`` inputs for a noise source, each tensor made when it is read.

    ``observation`` and ``nominal_observation`` (views of the step's rows of the numpy buffers) and
    the policy's outputs (``[N, ...]``; with one env, the unbatched outputs with a leading env dim):
    what the collector used to build as a dict, for the one or two entries a source reads.
    """

    __slots__ = ("_obs", "_nominal", "_out", "_single")

    def __init__(self, obs: np.ndarray, nominal: np.ndarray, out: Mapping[Any, torch.Tensor], single: bool) -> None:
        self._obs, self._nominal, self._out, self._single = obs, nominal, out, single

    def __getitem__(self, key: Any) -> torch.Tensor:
        if key == "observation":
            return torch.from_numpy(self._obs)
        if key == "nominal_observation":
            return torch.from_numpy(self._nominal)
        if key not in self._out:
            raise KeyError(key)
        value = self._out[key]
        return value.unsqueeze(0) if self._single else value

    def __iter__(self) -> Iterator[Any]:
        yield "observation"
        yield "nominal_observation"
        yield from (k for k in self._out if k not in ("observation", "nominal_observation"))

    def __len__(self) -> int:
        return 2 + sum(k not in ("observation", "nominal_observation") for k in self._out)


class VectorCollector:
    """Collects ``[num_envs, T]`` batches from gymnasium simulators with velocity noise.

    A drop-in for the ``Collector`` built by :func:`~torchrl_tg.training.factories.make_collector`
    (same keys, dtypes, values and random draws for a fixed seed); see the module docstring for
    why it exists and what it reproduces.

    Args:
        env_fns (sequence of callables): one ``() -> gymnasium.Env`` per environment.
        policy (nn.Module): a TensorDict actor reading ``"observation"`` (e.g. the project's
            ``ProbabilisticActor``). Run through :class:`LeanPolicy` when its structure allows,
            otherwise called on a TensorDict.

    Keyword Args:
        frames_per_batch (int): frames per yielded batch; a multiple of ``num_envs``.
        total_frames (int): iteration stops once this many frames were yielded; ``-1``: never.
        noise_std (float): standard deviation of the velocity noise. Defaults to ``0.0``.
        noise_distribution (str): ``"gaussian"``, ``"uniform"`` (on ``[-sqrt(3) std, sqrt(3) std]``),
            ``"kl_ball"`` (each episode's noise from a random sigma-point kernel at KL
            ``kl_radius`` from the Gaussian of ``noise_std``; :mod:`torchrl_tg.envs.kl_ball`) or
            ``"none"``. Defaults to ``"gaussian"``.
        kl_radius (float): ``kl_ball`` only: nats per step, summed over the velocity dims.
            Defaults to ``0.1``.
        num_sigma_points (int): ``kl_ball`` only: cells per velocity dim. Defaults to 9.
        velocity_indices (sequence of int, optional): perturbed velocity entries (default: the
            simulator registry's).
        seed (int or sequence of int, optional): an int: env ``i``'s simulator is seeded with the
            ``i``-th seed of :func:`torchrl_seed_chain` and its noise generator with ``seed + i``
            (what ``make_env`` does for a ``SerialEnv``); a sequence: one seed per env, env ``i``'s
            simulator and noise generator both seeded with ``seed[i]`` (what ``make_env(seed=seed[i])``
            does for one env: N independent episodes, as evaluation runs them); ``None``: unseeded.
        noise_source (callable, optional): ``fn(td) -> Tensor[N, D]`` replacing the nominal draw,
            called once per step on the ``[N]`` step TensorDict (used even with
            ``noise_distribution="none"``).
        clip_actions (bool): clip continuous actions to the action space for the simulator
            (the stored action stays unclipped). Defaults to ``True``.
        exploration_type (str): ``"random"`` (TorchRL's collector default), ``"deterministic"``,
            ``"mode"`` or ``"mean"``.
        track_traj_ids (bool): write ``("collector", "traj_ids")``. Defaults to ``True``.
        weights_from (nn.Module, optional): a module with ``policy``'s structure (e.g. the trainer's
            copy on an accelerator) whose weights :meth:`update_policy_weights_` copies into
            ``policy``; ``None`` (default): ``policy`` *is* the trainer's module.
        batched_step (bool): step the envs through
            :class:`~torchrl_tg.envs.batched_step.BatchedMujocoStep` (the env's Python once for
            all envs, bitwise ``env.step``) where it applies: ``Hopper-v5``, ``Walker2d-v5``,
            ``HalfCheetah-v5`` as ``gym.make`` returns them. ``False``, or any other env: one
            ``env.step`` per env. Defaults to ``True``.

    Examples:
        >>> import gymnasium as gym
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor
        >>> from torchrl_tg.collectors import VectorCollector
        >>> net = TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"])
        >>> actor = ProbabilisticActor(net, in_keys=["logits"], return_log_prob=True,
        ...                            distribution_class=torch.distributions.Categorical)
        >>> col = VectorCollector([lambda: gym.make("CartPole-v1")] * 2, actor, frames_per_batch=32,
        ...                       total_frames=64, noise_std=0.01, seed=0)
        >>> batch = next(iter(col))
        >>> batch.batch_size
        torch.Size([2, 16])
        >>> batch["next", "transition_noise"].shape
        torch.Size([2, 16, 2])
        >>> col.shutdown()
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], Any]],
        policy: nn.Module,
        *,
        frames_per_batch: int,
        total_frames: int = -1,
        noise_std: float = 0.0,
        noise_distribution: Literal["gaussian", "uniform", "kl_ball", "none"] = "gaussian",
        kl_radius: float = 0.1,
        num_sigma_points: int = 9,
        velocity_indices: Sequence[int] | None = None,
        seed: int | Sequence[int] | None = None,
        noise_source: Callable[[TensorDictBase], torch.Tensor] | None = None,
        clip_actions: bool = True,
        exploration_type: Literal["random", "deterministic", "mode", "mean"] = "random",
        track_traj_ids: bool = True,
        weights_from: nn.Module | None = None,
        batched_step: bool = True,
    ) -> None:
        n = len(env_fns)
        if n < 1:
            raise ValueError("VectorCollector: env_fns must not be empty.")
        if frames_per_batch < n or frames_per_batch % n:
            raise ValueError(
                f"VectorCollector: frames_per_batch={frames_per_batch} must be a positive multiple "
                f"of num_envs={n}."
            )
        noise_std = check_noise_config(
            noise_std, noise_distribution, owner="VectorCollector", std_name="noise_std",
            distribution_name="noise_distribution",
        )
        #: ``kl_ball``'s :class:`~torchrl_tg.envs.kl_ball.KLBall` (``None`` for the other distributions)
        self.kl_ball = make_kl_ball(noise_std, noise_distribution, kl_radius=kl_radius,
                                    num_sigma_points=num_sigma_points, owner="VectorCollector",
                                    std_name="noise_std")
        if exploration_type not in _INTERACTIONS:
            raise ValueError(f"VectorCollector: exploration_type must be one of {tuple(_INTERACTIONS)}.")
        self.num_envs = n
        self.frames_per_batch = int(frames_per_batch)
        self.total_frames = int(total_frames)
        self.policy = policy
        self.weights_from = weights_from
        self.noise_distribution = noise_distribution
        self._noise_source = None
        self._nominal_std = float(noise_std)
        self.set_noise_source(noise_source)
        self.track_traj_ids = track_traj_ids
        self.batched_step = batched_step
        self._stepper: BatchedMujocoStep | None | bool = False  # False: not looked for yet
        self._interaction = _INTERACTIONS[exploration_type]
        # NoisyVelocity's constants, as float32 tensors (same rounding as the transform)
        self._std, self._half_width = noise_scales(noise_std)
        self._lean = LeanPolicy.from_actor(policy)

        self.envs = [fn() for fn in env_fns]
        adapters, indices = [], None
        for env in self.envs:
            adapter, idx = find_simulator(env, velocity_indices)
            adapters.append(adapter)
            indices = idx
        self._adapters = adapters
        self.velocity_indices = tuple(indices)
        self._index_np = velocity_index(adapters[0], indices)
        self.noise_dim = len(indices)
        if self.kl_ball is not None:
            self.kl_ball.check_dim(self.noise_dim, owner="VectorCollector")

        space = self.envs[0].action_space
        self.discrete = not np.issubdtype(space.dtype, np.floating)
        self._low = self._high = None
        if not self.discrete and clip_actions:
            low, high = np.asarray(space.low), np.asarray(space.high)
            if np.all(low == low.flat[0]) and np.all(high == high.flat[0]):
                self._low, self._high = float(low.flat[0]), float(high.flat[0])
            else:
                self._low, self._high = torch.as_tensor(low), torch.as_tensor(high)
        self.obs_dim = int(np.prod(self.envs[0].observation_space.shape))

        self._generators = [torch.Generator() for _ in range(n)]
        self._make_draw_buffer()
        self._seed = seed
        self._frames = 0
        self._next_traj = 0
        self._started = False
        self.set_seed(seed)

    # ------------------------------------------------------------------ seeding / reset
    def set_seed(self, seed: int | Sequence[int] | None) -> None:
        """Seeds simulators and noise generators (see ``seed`` in the class docstring); resets on next use."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            seed = [int(x) for x in seed]
            if len(seed) != self.num_envs:
                raise ValueError(f"VectorCollector: {len(seed)} seeds for {self.num_envs} envs; give one per env")
            if len(set(seed)) < len(seed):
                warnings.warn(
                    f"VectorCollector: the seeds {seed} repeat, so envs with one seed run the same "
                    "episodes with the same noise; give distinct seeds (or one int: env i gets seed + i).",
                    UserWarning,
                    stacklevel=2,
                )
        self._seed = seed
        for i, g in enumerate(self._generators):
            if seed is None:
                g.seed()
            else:
                g.manual_seed(seed[i] if isinstance(seed, list) else int(seed) + i)
        self._started = False

    def _reset_all(self) -> None:
        n = self.num_envs
        if isinstance(self._seed, list):
            seeds = self._seed
        else:
            seeds = torchrl_seed_chain(self._seed, n) if self._seed is not None else [None] * n
        self._obs = np.zeros((n, self.obs_dim), np.float32)
        for i, env in enumerate(self.envs):
            if seeds[i] is not None:
                env.reset(seed=seeds[i])  # GymEnv.set_seed: reset(seed=...) ...
            self._obs[i] = env.reset()[0]  # ... then the collector's first reset
        self._nominal = self._obs.copy()
        self._noise = np.zeros((n, self.noise_dim), np.float32)
        k = self.kl_ball.num_sigma_points if self.kl_ball is not None else 0
        self._kernel_logits = np.zeros((n, self.noise_dim, k), np.float32)
        for i in range(n):
            self._redraw_kernel(i)
        self._steps = np.zeros(n, np.int64)
        self._returns = np.zeros(n, np.float32)
        self._traj = np.arange(n, dtype=np.int64)
        self._next_traj = n
        self._started = True

    def reset(self) -> None:
        """Resets every env (episode counters and carried state restart)."""
        self._reset_all()

    def _redraw_kernel(self, i: int) -> None:
        """``kl_ball``: env ``i``'s next episode's kernel, from its generator (a no-op otherwise)."""
        if self.kl_ball is not None:
            self.kl_ball.draw_logits(self._generators[i], (self.noise_dim,),
                                     out=torch.from_numpy(self._kernel_logits[i]))

    def _new_traj_id(self, i: int) -> int:  # noqa: ARG002  (env index: used by seed groups)
        """The trajectory id of env ``i``'s next episode (one counter for all envs)."""
        tid = self._next_traj
        self._next_traj += 1
        return tid

    # ------------------------------------------------------------------ policy
    def _policy_outputs(self, obs: torch.Tensor) -> dict[Any, torch.Tensor]:
        if self._lean is not None:
            return self._lean({"observation": obs}, self._interaction)
        from tensordict.nn import set_interaction_type

        td = TensorDict({"observation": obs}, batch_size=obs.shape[:-1])
        with set_interaction_type(self._interaction):
            td = self.policy(td)
        return {k: td.get(k) for k in td.keys(True, True) if k != "observation"}

    def _draw_noise(self, inputs_fn: Callable[[], Mapping[Any, torch.Tensor] | TensorDictBase]) -> np.ndarray | None:
        """``[N, D]`` noise for this step: one draw per env from its generator, or the source's.

        ``inputs_fn()`` gives the step's ``[N]`` inputs (``observation``, ``nominal_observation``,
        the policy's outputs), as a dict or a TensorDict; it is called only for a noise source,
        which gets them as a TensorDict.
        """
        n, d = self.num_envs, self.noise_dim
        if self._noise_source is not None:
            inputs = inputs_fn()
            if not (isinstance(inputs, TensorDictBase) or getattr(self._noise_source, "accepts_mappings", False)):
                inputs = TensorDict(dict(inputs), batch_size=[n])  # a general source gets the TensorDict it expects
            return noise_from_source(
                self._noise_source, inputs, (n, d), owner="VectorCollector", batch="num_envs"
            ).numpy()
        if self.noise_distribution == "none":
            return None
        if self.kl_ball is not None:
            # each env's kernel draws its uniforms from the env's generator; one sample for all
            # rows (elementwise: each row has the bits of that env's transform drawing alone)
            kernel = self.kl_ball.kernel(torch.from_numpy(self._kernel_logits))
            for rows, g in zip(self._uniform_rows, self._generators):
                kernel.draw_uniforms(rows[0].shape, g, out=rows)
            self._draw_buffer.copy_(kernel.sample_from_uniforms(self._uniforms))
            return self._draw_array
        draw_velocity_noise_rows(self.noise_distribution, self._std, self._half_width, self._draw_rows,
                                 self._generators, self._draw_buffer)
        return self._draw_array

    def _make_draw_buffer(self) -> None:
        """The reusable ``[num_envs, D]`` buffer of the nominal draw, its row views and numpy view.

        :meth:`_draw_noise` returns the numpy view: valid until the next step's draw (the step
        loop copies what it keeps).
        """
        self._draw_buffer = torch.empty((self.num_envs, self.noise_dim), dtype=torch.float32)
        self._draw_rows = list(self._draw_buffer.unbind(0))
        self._draw_array = self._draw_buffer.numpy()
        # kl_ball: the kernel's two float64 uniforms per env and dim (cells, then inside the cells)
        self._uniforms = tuple(torch.empty((self.num_envs, self.noise_dim), dtype=torch.float64)
                               for _ in range(2))
        self._uniform_rows = list(zip(*(u.unbind(0) for u in self._uniforms)))

    def _batched_stepper(self) -> tuple[BatchedMujocoStep | None, bool]:
        """The envs' :class:`BatchedMujocoStep` (or ``None``), and whether it also applies the noise.

        The noise goes through it only when every adapter is the built-in :class:`MujocoAdapter`
        without ``forward`` (a write of ``data.qvel``, then ``_get_obs()``); any other adapter
        keeps its own ``set_velocity`` / ``observe``.
        """
        if self._stepper is False:
            self._stepper = BatchedMujocoStep.for_envs(self.envs) if self.batched_step else None
        plain = all(type(a) is MujocoAdapter and not a.forward for a in self._adapters)
        return self._stepper, plain

    # ------------------------------------------------------------------ collection
    @torch.no_grad()
    def rollout(self) -> TensorDictBase:
        """Collects one batch of ``frames_per_batch`` frames.

        The rollout changes no weight or statistic, so the policy's :class:`LeanPolicy` and a noise
        source that offers ``frozen()`` (:class:`~torchrl_tg.modules.adversary.AdversaryNoiseSource`)
        run inside their ``frozen()`` context: constants taken once per batch, the same bits.
        """
        with contextlib.ExitStack() as stack:
            for part in (self._lean, self._noise_source):
                frozen = getattr(part, "frozen", None)
                if frozen is not None:
                    stack.enter_context(frozen())
            return self._collect()

    def _collect(self) -> TensorDictBase:
        if not self._started:
            self._reset_all()
        n, T = self.num_envs, self.frames_per_batch // self.num_envs
        obs_dim, D = self.obs_dim, self.noise_dim
        f32 = np.float32
        # time-major numpy buffers for the env side
        obs_b, nom_b, noise_b = np.empty((T, n, obs_dim), f32), np.empty((T, n, obs_dim), f32), np.empty((T, n, D), f32)
        steps_b, ret_b, traj_b = np.empty((T, n), np.int64), np.empty((T, n), f32), np.empty((T, n), np.int64)
        nobs_b, nnom_b, nnoise_b = np.empty((T, n, obs_dim), f32), np.empty((T, n, obs_dim), f32), np.zeros((T, n, D), f32)
        rew_b, nret_b = np.empty((T, n), f32), np.empty((T, n), f32)
        term_b, trunc_b = np.empty((T, n), bool), np.empty((T, n), bool)
        pol_steps: list[dict[Any, torch.Tensor]] = []  # the policy's outputs, stacked after the loop

        envs, adapters, idx = self.envs, self._adapters, self._index_np
        cur_obs, cur_nom, cur_noise = self._obs, self._nominal, self._noise
        cur_steps, cur_ret, cur_traj = self._steps, self._returns, self._traj
        single = n == 1
        discrete, low, high = self.discrete, self._low, self._high
        rewards, terms, truncs = [0.0] * n, [False] * n, [False] * n
        stepper, batched_perturb = self._batched_stepper()
        fast = False
        for t in range(T):
            obs_b[t] = cur_obs
            nom_b[t] = cur_nom
            noise_b[t] = cur_noise
            steps_b[t] = cur_steps
            ret_b[t] = cur_ret
            traj_b[t] = cur_traj
            obs_t = torch.from_numpy(obs_b[t])
            # one env: run the policy unbatched, like TorchRL on a batch-less env (same kernels)
            out = self._policy_outputs(obs_t[0] if single else obs_t)
            pol_steps.append(out)
            action = out["action"]
            if discrete:
                act_np = action.reshape(n).tolist()
            else:
                sim_action = action if low is None else action.clamp(low, high)
                act_np = sim_action.reshape(n, -1).numpy()

            def step_inputs(t=t, out=out) -> _StepInputs:
                return _StepInputs(obs_b[t], nom_b[t], out, single)

            noise = self._draw_noise(step_inputs)
            # step every env, then do the bookkeeping on [n] arrays (elementwise: the same bits
            # as per env; the envs are independent, so stepping one before another's reset or
            # perturbation changes nothing)
            nnom_t, nobs_t = nnom_b[t], nobs_b[t]
            if stepper is not None and not fast:
                fast = stepper.ready()  # after each env's first, checked, env.step
            if fast:
                rew_b[t], term_b[t], trunc_b[t] = stepper.step(act_np, nnom_t)
            else:
                for i in range(n):
                    o, r, term, trunc, _ = envs[i].step(act_np[i])
                    nnom_t[i] = o
                    rewards[i], terms[i], truncs[i] = r, term, trunc
                rew_b[t] = rewards  # float64 -> float32, as f32(r)
                term_b[t] = terms
                trunc_b[t] = truncs
            done = term_b[t] | trunc_b[t]
            nobs_t[:] = nnom_t
            if noise is not None:
                live = np.flatnonzero(~done)
                if fast and batched_perturb:
                    stepper.perturb(live, idx, noise[live], nobs_t)
                else:
                    for i in live:  # the noise moves the simulator of envs whose episode goes on
                        nobs_t[i] = perturb_velocity(adapters[i], idx, noise[i])
                nnoise_b[t, live] = noise[live]
            np.add(cur_ret, rew_b[t], out=nret_b[t])
            # the carried state (in place: a seed group's members hold views of it)
            cur_obs[:] = nobs_t
            cur_nom[:] = nnom_t
            cur_noise[:] = nnoise_b[t]
            cur_steps += 1
            cur_ret[:] = nret_b[t]
            for i in np.flatnonzero(done):
                cur_obs[i] = envs[i].reset()[0]
                cur_nom[i] = cur_obs[i]
                cur_noise[i] = 0.0
                cur_steps[i] = 0
                cur_ret[i] = 0.0
                cur_traj[i] = self._new_traj_id(i)
                self._redraw_kernel(i)
        self._frames += n * T
        # [T, n, ...] (one env: the unbatched outputs stacked, then the env dim)
        pol_b = {k: torch.stack([o[k] for o in pol_steps]) for k in pol_steps[0] if k != "observation"}
        if single:
            pol_b = {k: v.unsqueeze(1) for k, v in pol_b.items()}
        return self._assemble(
            n, T, obs_b, nom_b, noise_b, steps_b, ret_b, traj_b, nobs_b, nnom_b, nnoise_b,
            rew_b, nret_b, term_b, trunc_b, pol_b,
        )

    def _assemble(self, n, T, obs_b, nom_b, noise_b, steps_b, ret_b, traj_b, nobs_b, nnom_b,
                  nnoise_b, rew_b, nret_b, term_b, trunc_b, pol_b) -> TensorDictBase:
        def env_major(x: np.ndarray | torch.Tensor, *, col: bool = False) -> torch.Tensor:
            x = torch.from_numpy(x) if isinstance(x, np.ndarray) else x
            x = x.transpose(0, 1)
            if col:
                x = x.unsqueeze(-1)
            return x.contiguous()

        term, trunc = env_major(term_b, col=True), env_major(trunc_b, col=True)
        steps = env_major(steps_b, col=True)
        false = torch.zeros_like(term)
        root = {
            "observation": env_major(obs_b),
            "nominal_observation": env_major(nom_b),
            "transition_noise": env_major(noise_b),
            "step_count": steps,
            "episode_reward": env_major(ret_b, col=True),
            "done": false,
            "terminated": false.clone(),
            "truncated": false.clone(),
            **{k: env_major(v) for k, v in pol_b.items()},
        }
        nxt = {
            "observation": env_major(nobs_b),
            "nominal_observation": env_major(nnom_b),
            "transition_noise": env_major(nnoise_b),
            "reward": env_major(rew_b, col=True),
            "episode_reward": env_major(nret_b, col=True),
            "step_count": steps + 1,
            "terminated": term,
            "truncated": trunc,
            "done": term | trunc,
        }
        root["next"] = TensorDict(nxt, batch_size=[n, T])
        if self.track_traj_ids:
            root["collector"] = TensorDict({"traj_ids": env_major(traj_b)}, batch_size=[n, T])
        td = TensorDict(root, batch_size=[n, T])
        if n == 1:
            td = td.squeeze(0)
        return td

    def __iter__(self) -> Iterator[TensorDictBase]:
        yielded = 0
        while self.total_frames < 0 or yielded < self.total_frames:
            batch = self.rollout()
            yielded += batch.numel()
            yield batch

    # ------------------------------------------------------------------ Collector-like API
    def update_policy_weights_(self, *args: Any, **kwargs: Any) -> None:
        """Copies ``weights_from``'s parameters and buffers into the collecting policy.

        A no-op without ``weights_from``: the policy then shares the trainer's parameters.
        """
        if self.weights_from is not None:
            with torch.no_grad():
                self.policy.load_state_dict(self.weights_from.state_dict())

    def shutdown(self) -> None:
        """Closes the simulators."""
        for env in self.envs:
            env.close()

    @property
    def noise_source(self) -> NoiseSource | None:
        """The callable replacing the nominal draw, or ``None``; change it with :meth:`set_noise_source`."""
        return self._noise_source

    @noise_source.setter
    def noise_source(self, fn: NoiseSource | None) -> None:
        raise noise_source_assignment_error(
            "VectorCollector", name="collector", signature="fn(td) -> Tensor[num_envs, D]"
        )

    def set_noise_source(self, fn: NoiseSource | None) -> None:
        """Sets (or removes, with ``None``) the callable replacing the nominal noise draw."""
        self._noise_source = check_noise_source(fn, owner="VectorCollector", std=self._nominal_std,
                                                std_name="noise_std")

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue collection exactly (``weights_only``-loadable)."""
        if not self._started:
            self._reset_all()
        return {
            "num_envs": self.num_envs,
            "carrier": {
                "observation": torch.from_numpy(self._obs.copy()),
                "nominal_observation": torch.from_numpy(self._nominal.copy()),
                "transition_noise": torch.from_numpy(self._noise.copy()),
                "step_count": torch.from_numpy(self._steps.copy()),
                "episode_reward": torch.from_numpy(self._returns.copy()),
                "traj_ids": torch.from_numpy(self._traj.copy()),
            },
            "next_traj_id": int(self._next_traj),
            "frames": int(self._frames),
            "envs": [gym_env_state(env) for env in self.envs],
            "noise_rng": [g.get_state() for g in self._generators],
            **({"kernel_logits": torch.from_numpy(self._kernel_logits.copy())} if self.kl_ball is not None else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output (same ``num_envs``)."""
        if int(state["num_envs"]) != self.num_envs:
            raise CheckpointError(
                f"checkpoint has {state['num_envs']} envs, this collector has {self.num_envs}"
            )
        if not self._started:
            self._reset_all()  # gymnasium refuses step() before a reset; the state is overwritten
        c = state["carrier"]
        self._obs = c["observation"].numpy().astype(np.float32, copy=True)
        self._nominal = c["nominal_observation"].numpy().astype(np.float32, copy=True)
        self._noise = c["transition_noise"].numpy().astype(np.float32, copy=True)
        self._steps = c["step_count"].numpy().astype(np.int64, copy=True)
        self._returns = c["episode_reward"].numpy().astype(np.float32, copy=True)
        self._traj = c["traj_ids"].numpy().astype(np.int64, copy=True)
        self._next_traj = int(state["next_traj_id"])
        self._frames = int(state.get("frames", 0))
        for env, snap in zip(self.envs, state["envs"]):
            set_gym_env_state(env, snap)
        for g, rng in zip(self._generators, state["noise_rng"]):
            g.set_state(rng)
        if self.kl_ball is not None:
            if "kernel_logits" not in state:
                raise CheckpointError("resume: noise distribution 'kl_ball', but the checkpoint holds no "
                                      "kernel_logits (it was written with another noise distribution)")
            self._kernel_logits[...] = state["kernel_logits"].numpy()
        self._started = True

    #: names :mod:`torchrl_tg.collectors.state` looks for (``Collector.state_dict`` means
    #: something else in TorchRL, so the checkpoint code dispatches on these)
    collector_state = state_dict
    load_collector_state = load_state_dict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, frames_per_batch={self.frames_per_batch}, "
            f"noise={self.noise_distribution}:{float(self._std)}, lean_policy={self._lean is not None})"
        )
