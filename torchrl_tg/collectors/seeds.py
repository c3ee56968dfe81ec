"""Collection for S independent runs (seeds) in one process: one step loop over all their envs.

:class:`SeedGroupCollector` is built from S :class:`~torchrl_tg.collectors.VectorCollector`\\ s, one
per seed, each configured exactly as a single run with that seed builds it (simulator seeds, noise
generators, noise source, policy). It steps all ``S x num_envs`` simulators in one loop and writes
one ``[S x num_envs, T]`` batch, which :meth:`SeedGroupCollector.split` cuts into the S batches of
the single runs:

- the envs, their adapters and noise generators are the members' own objects;
- each seed's policy draws (actions) and noise-source draws (``collection=adversarial``) come from
  that seed's own torch generator state (:class:`SeedRNG`): the state is swapped into torch's global
  generator around the seed's calls, so the single-run code path, which draws from the global
  generator, is unchanged, and each seed draws the numbers its single run draws;
- trajectory ids are counted per seed;
- the members' carried step state is a view of the group's, so each member's ``state_dict()`` is
  the checkpoint a single run would write (a seed's checkpoint resumes as a single run, and S
  single-run checkpoints resume as a group).

The policy runs as one batched call per step (:class:`StackedActor`: the seeds' normalisers and
MLPs as :mod:`torchrl_tg.modules.stacked`'s stacked networks, one ``baddbmm`` per layer, the
update's implementation too; per-seed draws), or, for actors it does not recognise, once per seed
on that seed's rows. Inside :meth:`SeedGroupCollector.rollout` (which changes no weight or
statistic) the stacked actor and adversary run per-rollout plans (:meth:`StackedActor.frozen`,
:meth:`StackedAdversary.frozen`: stacked weights and statistics taken once, no module
``__call__``, kernel object or cache look-up per step, one uniform draw per seed and step; the
same operations on the same tensors, so the same bits as their usual calls,
``tests/test_seed_rollout_plans.py``). Everything else of the step (env stepping, buffers, the
nominal noise draw, noise bookkeeping) is shared. The batched matrix products round differently from a single run's
``F.linear`` in the last bits, so a seed's batch equals its single run's to float32 rounding (and
its trajectories drift apart slowly from there), not bit for bit; ``tests/test_seeds.py`` states
the measured tolerances.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn

from torchrl_tg.collectors.vector import VectorCollector
from torchrl_tg.envs.noise import noise_from_source
from torchrl_tg.modules.stacked import (
    SeedParams,
    StackCache,
    StackedHead,
    StackedNormalizer,
    flat_layers,
    run_stacked_layers,
)

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # the constant of torch's Normal.log_prob

__all__ = ["SeedGroupCollector", "SeedRNG", "StackedActor", "StackedAdversary"]


class SeedRNG:
    """One torch generator per seed, swapped into the global generator around that seed's work.

    A single run draws its initial weights, actions, adversary noise and minibatch permutations from
    torch's global generator after ``torch.manual_seed(seed)``. Giving each seed of a group its own
    generator, and making it the global generator's state around every call made for that seed
    (:meth:`use`), makes seed ``s``'s draws the ones a single run with seed ``s`` makes, whatever the
    other seeds draw in between. Hot loops that draw directly (the batched policy's action noise)
    pass :meth:`generator` ``(s)`` to the draw instead: a CPU ``torch.Generator`` holding the global
    generator's state draws the same numbers for the same calls, without the two state copies
    (~5 KB each) of a swap.

    Args:
        states (sequence of ByteTensor): initial states (``torch.get_rng_state()`` of each seed).

    Examples:
        >>> import torch
        >>> rng = SeedRNG.from_seeds([3, 4])
        >>> with rng.use(1):
        ...     a = torch.rand(2)
        >>> b = torch.rand(2, generator=rng.generator(0))
        >>> _ = torch.manual_seed(4)
        >>> bool((a == torch.rand(2)).all())
        True
        >>> _ = torch.manual_seed(3)
        >>> bool((b == torch.rand(2)).all())
        True
    """

    def __init__(self, states: Sequence[torch.Tensor]) -> None:
        self._generators = []
        for st in states:
            g = torch.Generator()
            g.set_state(st.clone())
            self._generators.append(g)

    @classmethod
    def from_seeds(cls, seeds: Sequence[int]) -> SeedRNG:
        """States equal to ``torch.manual_seed(s)`` for each seed (the global state is kept)."""
        keep = torch.get_rng_state()
        states = []
        for s in seeds:
            torch.manual_seed(int(s))
            states.append(torch.get_rng_state())
        torch.set_rng_state(keep)
        return cls(states)

    def __len__(self) -> int:
        return len(self._generators)

    @property
    def states(self) -> list[torch.Tensor]:
        """Each seed's current generator state."""
        return [g.get_state() for g in self._generators]

    def generator(self, s: int) -> torch.Generator:
        """Seed ``s``'s generator, for draws made outside :meth:`use` (``generator=`` argument)."""
        return self._generators[s]

    @contextlib.contextmanager
    def use(self, s: int):
        """Runs the block with seed ``s``'s state as torch's global generator state (then saves it)."""
        g = self._generators[s]
        torch.set_rng_state(g.get_state())
        try:
            yield
        finally:
            g.set_state(torch.get_rng_state())


def _same_structure(layers: list[list[nn.Module]]) -> bool:
    """Whether every seed's layers have the first seed's types and weight shapes."""
    def signature(seed_layers):
        return [(type(a), tuple(a.weight.shape) if isinstance(a, nn.Linear) else None) for a in seed_layers]

    return all(signature(x) == signature(layers[0]) for x in layers)


class _SeedCall:
    """What :class:`StackedActor` and :class:`StackedAdversary` share around their stacked network.

    The seeds' generators (for the per-seed draws, :meth:`SeedRNG.generator`), one
    :class:`~torchrl_tg.modules.stacked.StackCache` for every stacked weight, scale and normaliser
    statistic of the call (checked once per rollout inside :meth:`frozen`), and reusable ``[S, ...]``
    buffers whose seed rows the per-seed draws fill in place (:meth:`_rows`).
    """

    def __init__(self, rng: SeedRNG) -> None:
        self.rng = rng
        self._generators = [rng.generator(s) for s in range(len(rng))]
        self.cache = StackCache()
        self._row_buffers: dict[Any, tuple[torch.Tensor, list[torch.Tensor]]] = {}
        #: the per-rollout plan while :meth:`frozen` is active (``None`` otherwise)
        self._plan: Any = None

    @contextlib.contextmanager
    def frozen(self, **plan_kwargs: Any) -> Iterator[None]:
        """Within it (one rollout, which changes no weight, scale or statistic), each cached stack
        is checked against its tensors once, not at every call (:meth:`StackCache.frozen`), and the
        calls run a per-rollout plan where the subclass has one (:meth:`_build_plan`: the stacked
        constants taken once, the same operations on the same tensors, so the same bits)."""
        with self.cache.frozen():
            self._plan = self._build_plan(**plan_kwargs)
            try:
                yield
            finally:
                self._plan = None

    def _build_plan(self, **kwargs: Any) -> Any:  # noqa: ARG002
        return None

    def _rows(self, name: Any, shape: Sequence[int], dtype: torch.dtype,
              device: torch.device | str = "cpu") -> tuple[torch.Tensor, list[torch.Tensor]]:
        """A reusable ``[S, ...]`` buffer and its seed rows, made once per (name, shape, dtype): the
        per-seed draws fill the rows in place, and only new tensors computed from the buffer leave
        the call that filled it."""
        key = (name, tuple(shape), dtype)
        hit = self._row_buffers.get(key)
        if hit is None:
            buf = torch.empty(tuple(shape), dtype=dtype, device=device)
            hit = self._row_buffers[key] = (buf, list(buf.unbind(0)))
        return hit


class StackedActor(_SeedCall):
    """One batched policy call for S seeds' actors, with each seed's own random draws.

    Recognises the project's two actors (``make_models``): an
    :class:`~torchrl_tg.modules.ObservationNormalizer`, then either a head ``nn.Sequential(MLP,
    AddStateIndependentNormalScale)`` under an ``IndependentNormal`` ``ProbabilisticActor``
    (continuous actions) or an MLP head writing ``"logits"`` under a ``torch.distributions.Categorical``
    one (discrete actions), of ``nn.Linear`` layers and stateless activations, sampled with
    ``return_log_prob``. Per step:

    - the seeds' normalisers and MLPs run as one
      :class:`~torchrl_tg.modules.stacked.StackedNormalizer` and one
      :class:`~torchrl_tg.modules.stacked.StackedHead` (one ``torch.baddbmm`` per layer over the
      seeds' stacked weights, the update's implementation too);
    - the ``exp`` scale mapping, ``loc + eps * scale`` (or the logits' normalisation and softmax) and
      the distribution's ``log_prob`` run once on ``[S, ...]`` tensors; the stacked weights, scales
      and normaliser statistics are rebuilt only when they change;
    - the draw is made per seed, with the single run's shape, from that seed's generator
      (:meth:`SeedRNG.generator`), into that seed's (reused) row: ``eps`` of ``Normal.rsample``, or
      ``Categorical.sample``'s ``torch.multinomial`` on that seed's probabilities. So each seed's
      random stream is its single run's, draw for draw.

    Each seed's outputs equal its own actor's to float32 rounding (the batched matrix products
    round differently from the single run's ``F.linear``); ``tests/test_seeds.py`` compares them
    with the per-seed reference within measured tolerances.

    :meth:`from_actors` returns ``None`` for any other structure (the collector then calls each
    seed's policy on its own rows).
    """

    def __init__(self, normalizers, networks, scales, lean, rng: SeedRNG, interaction) -> None:
        super().__init__(rng)
        #: each seed's own MLP (an ``nn.Sequential`` of its actor's layers, parameters shared)
        self.networks = networks
        self.normalizer = StackedNormalizer(normalizers, self.cache)
        self.network = StackedHead(networks[0], SeedParams(networks, self.cache))
        self.scales = scales
        self._lean = lean
        self._interaction = interaction
        prob = lean._prob
        self._dist_cls = prob.distribution_class
        #: Categorical actor (``scales`` is then empty)
        self.discrete = self._dist_cls is torch.distributions.Categorical
        # what the single run's distribution would check (torch's validate_args default)
        self._validate = bool(torch.distributions.Distribution._validate_args)
        self._sample_key = prob.dist_sample_keys[0]
        self._log_prob_key = prob.log_prob_key
        self._norm_keys = (normalizers[0].in_keys[0], normalizers[0].out_keys[0])
        self._scale_params = [sc.state_independent_scale for sc in scales]

    @classmethod
    def from_actors(cls, members: Sequence[VectorCollector], rng: SeedRNG) -> StackedActor | None:
        from tensordict.nn import AddStateIndependentNormalScale, InteractionType, TensorDictModule
        from torchrl.modules.distributions import IndependentNormal

        from torchrl_tg.collectors.policy import _leaves
        from torchrl_tg.modules import ObservationNormalizer

        if any(m._lean is None for m in members) or members[0]._interaction is not InteractionType.RANDOM:
            return None
        normalizers, layers, scales = [], [], []
        dist_classes = set()
        for m in members:
            leaves = _leaves(m.policy)
            lean = m._lean
            dist_cls = lean._prob.distribution_class
            if (leaves is None or len(leaves) != 3 or not isinstance(leaves[0], ObservationNormalizer)
                    or type(leaves[1]) is not TensorDictModule or lean._log_prob_key is None
                    or dist_cls not in (IndependentNormal, torch.distributions.Categorical) or lean._dist_kwargs):
                return None
            dist_classes.add(dist_cls)
            norm, head = leaves[0], leaves[1]
            if list(head.in_keys) != [norm.out_keys[0]] or list(head.out_keys) != list(lean._dist_in_keys):
                return None
            mods = list(head.module) if isinstance(head.module, nn.Sequential) else [head.module]
            if dist_cls is IndependentNormal:
                if not mods or not isinstance(mods[-1], AddStateIndependentNormalScale):
                    return None
                scale = mods[-1]
                if scale.scale_mapping != "exp":
                    return None
                scales.append(scale)
                mods = mods[:-1]
            flat = flat_layers(nn.Sequential(*mods))
            if flat is None:
                return None
            normalizers.append(norm)
            layers.append(flat)
        if len(dist_classes) != 1 or not _same_structure(layers):
            return None
        if len({n.clip for n in normalizers}) != 1 or len({s.scale_lb for s in scales}) > 1:
            return None
        networks = [nn.Sequential(*flat) for flat in layers]
        return cls(normalizers, networks, scales, members[0]._lean, rng, members[0]._interaction)

    def __call__(self, obs: torch.Tensor) -> dict[Any, torch.Tensor]:
        """``obs``: ``[S, D]`` (one env per seed: each row is a single run's unbatched input) or
        ``[S, n, D]``; returns the actor's outputs with the same leading dims."""
        plan = self._plan
        if plan is not None:
            out = plan(obs)
            if out is not None:
                return out
        h = self.normalizer(obs)
        out: dict[Any, torch.Tensor] = {self._norm_keys[1]: h}
        h = self.network(h)
        if self.discrete:
            self._categorical(h, out)
        else:
            self._normal(h, out)
        return out

    def _build_plan(self) -> _StackedGaussianPlan | None:  # noqa: D102
        return _StackedGaussianPlan.build(self)

    def _scale_terms(self, shape: torch.Size, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The scale and ``log_prob``'s scale-only terms (``2 scale^2``, ``log scale``) for ``loc``
        of ``shape`` and ``dtype``: they change when the scales do (once per batch), not per step."""
        S = len(self._generators)
        params = self._scale_params

        def scale_terms() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            param = torch.stack([p.detach() for p in params])
            param = param.reshape((S,) + (1,) * (len(shape) - param.ndim) + tuple(param.shape[1:]))
            scale = torch.exp(param.expand(shape)).clamp_min(self.scales[0].scale_lb)
            return scale, 2 * scale**2, scale.log()

        return self.cache.get(("scale", shape, dtype), params, scale_terms)

    def _normal(self, loc: torch.Tensor, out: dict[Any, torch.Tensor]) -> None:
        scale, two_var, log_scale = self._scale_terms(loc.shape, loc.dtype)
        keys = self._lean._dist_in_keys
        out[keys[0]], out[keys[1]] = loc, scale
        # Normal.rsample's draw (torch.empty(shape).normal_()) with the single run's shape, from
        # each seed's generator, into that seed's (contiguous) row
        eps, rows = self._rows("eps", loc.shape, loc.dtype, loc.device)
        for row, g in zip(rows, self._generators):
            row.normal_(generator=g)
        action = loc + eps * scale
        out[self._sample_key] = action
        # IndependentNormal(loc, scale).log_prob(action), written out (torch's Normal.log_prob, then
        # Independent's sum over the last dim) without building two distribution objects per step
        if self._validate and not bool(torch.isfinite(loc).all()):
            raise ValueError("StackedActor: the actor's loc is not finite (a diverged policy?).")
        log_prob = -((action - loc) ** 2) / two_var - log_scale - _LOG_SQRT_2PI
        out[self._log_prob_key] = log_prob.sum(-1)

    def _categorical(self, logits: torch.Tensor, out: dict[Any, torch.Tensor]) -> None:
        out[self._lean._dist_in_keys[0]] = logits
        if not bool(torch.isfinite(logits).all()):
            raise ValueError("StackedActor: the actor's logits are not finite (a diverged policy?).")
        # Categorical(logits=...): normalised logits and softmax probabilities (row-wise). Its
        # sample() is torch.multinomial(probs_2d, 1, True), which for one sample per row is
        # argmax(probs / q) with q ~ Exp(1) drawn over the [rows, K] probabilities from the
        # generator (the same draws and generator state on torch 2.13: tests/test_seeds.py
        # compares the generator states with the single runs'). Drawing q per seed into its row
        # and taking one argmax replaces S multinomial calls.
        log_pmf = logits - logits.logsumexp(dim=-1, keepdim=True)
        probs = F.softmax(log_pmf, dim=-1)
        q, rows = self._rows("q", probs.shape, probs.dtype, probs.device)
        for row, g in zip(rows, self._generators):
            row.exponential_(1, generator=g)
        action = (probs / q).argmax(-1)
        out[self._sample_key] = action
        out[self._log_prob_key] = log_pmf.gather(-1, action.unsqueeze(-1)).squeeze(-1)


class StackedAdversary(_SeedCall):
    """One batched noise-source call for S seeds' transition adversaries (``collection=adversarial``).

    Recognises members whose ``noise_source`` is the project's
    :class:`~torchrl_tg.modules.adversary.AdversaryNoiseSource` drawing from torch's global
    generator, on :class:`~torchrl_tg.modules.TransitionAdversary` members with an MLP network
    (continuous actions, or index actions one-hot encoded as the adversary does). Per step: the
    network input (normalised observation, action), the MLP (one
    :class:`~torchrl_tg.modules.stacked.StackedHead`) and the kernel's sampling run once on all
    seeds' rows; the sampling's uniforms are drawn per seed, with the single run's shapes and order,
    from that seed's generator
    (:meth:`~torchrl_tg.modules.adversary.SigmaPointKernel.draw_uniforms`), so each seed's random
    stream is the single run's, and its noise equals the single run's to float32 rounding of the
    network (``tests/test_seeds.py``).

    :meth:`from_members` returns ``None`` for anything else (the group then calls each seed's noise
    source on its own rows, under that seed's generator).
    """

    def __init__(self, adversaries, rng: SeedRNG, per_seed_envs: int) -> None:
        super().__init__(rng)
        self.adversaries, self.per_seed_envs = adversaries, per_seed_envs
        first = adversaries[0]
        self.normalizer = (StackedNormalizer([a.normalizer for a in adversaries], self.cache)
                           if first.normalizer is not None else None)
        self.network = StackedHead(first.network, SeedParams([a.network for a in adversaries], self.cache))
        self._keys = first._tensor_keys
        self._dk = (first.velocity_dim, first.num_sigma_points)

    @classmethod
    def from_members(cls, members: Sequence[VectorCollector], rng: SeedRNG) -> StackedAdversary | None:
        from torchrl_tg.modules.adversary import AdversaryNoiseSource

        sources = [m._noise_source for m in members]
        if not all(isinstance(x, AdversaryNoiseSource) and x.generator is None for x in sources):
            return None
        advs = [x.adversary for x in sources]
        first = advs[0]
        layers = [flat_layers(a.network) for a in advs]
        if any(x is None for x in layers) or not _same_structure(layers):
            return None
        for a in advs:
            if ((a.normalizer is None) != (first.normalizer is None) or a.std != first.std
                    or a.ratio_mode != first.ratio_mode or a.velocity_dim != first.velocity_dim
                    or a.num_sigma_points != first.num_sigma_points or a.num_actions != first.num_actions):
                return None
        if first.normalizer is not None and len({a.normalizer.clip for a in advs}) != 1:
            return None
        return cls(advs, rng, members[0].num_envs)

    def frozen(self, normalized_key: Any = None):
        """:meth:`_SeedCall.frozen` with :class:`_StackedSamplingPlan`. ``normalized_key``: where
        the step's inputs hold the observation normalised by every seed's adversary's own
        normaliser (the stacked actor's output when actor and adversary share their normalisers,
        which :meth:`SeedGroupCollector.rollout` checks); the plan then reads it instead of
        normalising again (elementwise operations on the same statistics: the same bits)."""
        return super().frozen(normalized_key=normalized_key)

    def _build_plan(self, normalized_key: Any = None) -> _StackedSamplingPlan | None:
        return _StackedSamplingPlan.build(self, normalized_key)

    def __call__(self, tensordict: TensorDictBase | Mapping[Any, torch.Tensor]) -> torch.Tensor:
        """Noise ``[S x n, D]`` for the group's ``[S x n]`` step inputs (seed-major rows), given as a
        TensorDict or a dict with the adversary's observation and action keys."""
        plan = self._plan
        if plan is not None:
            out = plan(tensordict)
            if out is not None:
                return out
        S, n = len(self.adversaries), self.per_seed_envs
        keys = self._keys
        obs = tensordict.get(keys.observation)
        action = tensordict.get(keys.action)
        obs = obs.reshape(S, n, obs.shape[-1])
        if not obs.is_floating_point():
            obs = obs.to(torch.get_default_dtype())
        if self.normalizer is not None:
            obs = self.normalizer(obs)
        # the adversary's own action features (a cast, or the one-hot of index actions): elementwise
        features = self.adversaries[0]._action_features(action.reshape(S, n, *action.shape[1:]), obs)
        h = torch.cat([obs, features], -1)
        logits = self.network(h).unflatten(-1, self._dk)  # [S, n, D, K]
        dist = self.adversaries[0].dist_from_logits(logits)
        # each seed's uniforms, with the single run's shape and order, into its rows of reusable buffers
        buffers = [self._rows(("uniform", i), (S, n, self._dk[0]), torch.float64)
                   for i in range(dist.num_uniforms)]
        for s, g in enumerate(self._generators):
            dist.draw_uniforms((n, self._dk[0]), g, out=[rows[s] for _, rows in buffers])
        return dist.sample_from_uniforms([u for u, _ in buffers]).reshape(S * n, self._dk[0])


class _StackedGaussianPlan:
    """One rollout's :class:`StackedActor` call for Gaussian actors, its stacked constants taken once.

    The operations of the usual call (:class:`~torchrl_tg.modules.stacked.StackedNormalizer`,
    :class:`~torchrl_tg.modules.stacked.StackedHead`, :meth:`StackedActor._normal`) on the same
    stacked tensors, in the same order, with the same per-seed draws into the same reused rows:
    the same bits and generator states (``tests/test_seed_rollout_plans.py``). Not done per step:
    the cache look-ups and closures for the stacked statistics, weights and scale terms, the
    weights' ``unsqueeze``/``transpose`` views and the activations' ``nn.Module.__call__``. The
    constants are taken at the first call with each input shape (inside the rollout, which changes
    none of them); an input the usual call would cast (a non-float observation) takes the usual call.
    """

    def __init__(self, actor: StackedActor, layers: list) -> None:
        self.actor, self.layers = actor, layers
        self.clip = float(actor.normalizer.clip)
        self.finite_clip = math.isfinite(self.clip)
        self.generators = actor._generators
        self.norm_key = actor._norm_keys[1]
        self.loc_key, self.scale_key = actor._lean._dist_in_keys
        self.sample_key, self.log_prob_key = actor._sample_key, actor._log_prob_key
        self.validate = actor._validate
        self._consts: dict[tuple, tuple] = {}

    @classmethod
    def build(cls, actor: StackedActor) -> _StackedGaussianPlan | None:
        """The plan for ``actor``'s current tensors, or ``None`` (a Categorical actor, a head the
        stacked call runs through ``vmap``, forward hooks)."""
        if actor.discrete or len(actor._lean._dist_in_keys) != 2:
            return None
        layers = actor.network.layer_plan()
        return None if layers is None else cls(actor, layers)

    def __call__(self, obs: torch.Tensor) -> dict[Any, torch.Tensor] | None:
        key = (obs.shape, obs.dtype)
        consts = self._consts.get(key)
        if consts is None:
            if not obs.is_floating_point():
                return None
            mean, std = self.actor.normalizer.stats(obs)
        else:
            mean, std, scale, two_var, log_scale, eps, rows = consts
        h = (obs - mean) / std  # StackedNormalizer (obs.to(dtype) is obs itself for a float obs)
        if self.finite_clip:
            h = h.clamp(-self.clip, self.clip)
        loc = run_stacked_layers(self.layers, h)
        if consts is None:
            scale, two_var, log_scale = self.actor._scale_terms(loc.shape, loc.dtype)
            eps, rows = self.actor._rows("eps", loc.shape, loc.dtype, loc.device)
            self._consts[key] = (mean, std, scale, two_var, log_scale, eps, rows)
        for row, g in zip(rows, self.generators):
            row.normal_(generator=g)
        action = loc + eps * scale
        if self.validate and not bool(torch.isfinite(loc).all()):
            raise ValueError("StackedActor: the actor's loc is not finite (a diverged policy?).")
        log_prob = -((action - loc) ** 2) / two_var - log_scale - _LOG_SQRT_2PI
        return {self.norm_key: h, self.loc_key: loc, self.scale_key: scale, self.sample_key: action,
                self.log_prob_key: log_prob.sum(-1)}


class _StackedSamplingPlan:
    """One rollout's :class:`StackedAdversary` call (exact mode, CPU), its constants taken once.

    The operations of the usual call on the same tensors in the same order: the network input,
    the stacked MLP, ``log_softmax`` in float64 (``dtype=`` casts first, as the kernel's
    ``logits.to(float64)`` does), the cumulative weights and the CPU branch of
    :meth:`~torchrl_tg.modules.adversary.SigmaPointKernel.sample_from_uniforms`. Not done per
    step: a :class:`~torchrl_tg.modules.adversary.SigmaPointKernel` built and validated, the
    cache look-ups, views and activations' ``__call__`` of the stacked network, and one of the two
    uniform draws per seed: each seed's two ``[n, D]`` uniform tensors are one contiguous
    ``[2, n, D]`` row of a reused ``[S, 2, n, D]`` buffer, filled by one ``uniform_`` from that
    seed's generator (CPU ``uniform_`` fills element by element, so it draws what the two calls
    drew: generator states equal, ``tests/test_seed_rollout_plans.py``). With ``normalized_key``
    the normalised observation is read from the step's inputs instead of computed again. A step it
    does not cover (a non-float or differently typed input, a missing key) returns ``None`` before
    any draw and takes the usual call.
    """

    def __init__(self, adv: StackedAdversary, layers: list, tables: Any, out_dtype: torch.dtype,
                 normalized_key: Any) -> None:
        first = adv.adversaries[0]
        self.adv, self.layers, self.tables, self.out_dtype = adv, layers, tables, out_dtype
        self.S, self.n = len(adv.adversaries), adv.per_seed_envs
        self.obs_key, self.action_key = adv._keys.observation, adv._keys.action
        self.normalized_key = normalized_key if adv.normalizer is not None else None
        self.clip = float(adv.normalizer.clip) if adv.normalizer is not None else math.inf
        self.finite_clip = math.isfinite(self.clip)
        self.shape_dk = adv._dk
        self.k, self.std = first.num_sigma_points, float(first.std)
        self.generators = adv._generators
        self._stats: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
        self._uniforms: dict[tuple, tuple] = {}

    @classmethod
    def build(cls, adv: StackedAdversary, normalized_key: Any = None) -> _StackedSamplingPlan | None:
        """The plan for ``adv``'s current tensors, or ``None`` (thesis mode, parameters off the CPU
        or of mixed dtypes, a network the stacked call runs through ``vmap``, forward hooks,
        cell tables that underflow)."""
        from torchrl_tg.modules.sigma_points import _cell_tables

        first = adv.adversaries[0]
        if first.ratio_mode != "exact":
            return None
        layers = adv.network.layer_plan()
        params = [t for a in adv.adversaries for t in a.network.parameters()]
        if layers is None or not params or any(t.device.type != "cpu" for t in params):
            return None
        out_dtype = params[0].dtype
        if out_dtype not in (torch.float32, torch.float64) or any(t.dtype != out_dtype for t in params):
            return None
        tables = _cell_tables(first.num_sigma_points, float(first.std), "cpu")
        if tables.any_underflow:
            return None
        return cls(adv, layers, tables, out_dtype, normalized_key)

    def __call__(self, inputs: TensorDictBase | Mapping[Any, torch.Tensor]) -> torch.Tensor | None:
        from torchrl_tg.modules.sigma_points import _truncated_normal_in_cell_cpu, select_cells_cpu

        S, n, dtype = self.S, self.n, self.out_dtype
        obs = inputs.get(self.obs_key)
        action = inputs.get(self.action_key)
        if obs.dtype is not dtype or action.dtype is not dtype:
            return None  # a cast or index actions: the usual call
        obs = obs.reshape(S, n, obs.shape[-1])
        if self.normalized_key is not None:
            normalized = inputs.get(self.normalized_key, None)
            if normalized is None or normalized.dtype is not dtype:
                return None
            obs = normalized.reshape(obs.shape)
        elif self.adv.normalizer is not None:
            stats = self._stats.get(obs.shape)
            if stats is None:
                stats = self._stats[obs.shape] = self.adv.normalizer.stats(obs)
            obs = (obs - stats[0]) / stats[1]
            if self.finite_clip:
                obs = obs.clamp(-self.clip, self.clip)
        h = torch.cat([obs, action.reshape(S, n, *action.shape[1:])], -1)
        logits = run_stacked_layers(self.layers, h).unflatten(-1, self.shape_dk)  # [S, n, D, K]
        cdf = torch.log_softmax(logits, -1, dtype=torch.float64).exp_().cumsum(-1)
        shape = logits.shape[:-1]
        buffers = self._uniforms.get(shape)
        if buffers is None:
            both = torch.empty((S, 2, *shape[1:]), dtype=torch.float64)
            buffers = self._uniforms[shape] = (list(both.unbind(0)), both[:, 0].numpy(), both[:, 1])
        rows, u_cells, u_in = buffers
        for row, g in zip(rows, self.generators):  # each seed's cells' uniforms, then its in-cell ones
            row.uniform_(generator=g)
        cells = select_cells_cpu(cdf.numpy(), u_cells, self.k)
        noise = _truncated_normal_in_cell_cpu(cells, u_in, self.tables, self.std, dtype)
        return noise.reshape(S * n, self.shape_dk[0])


class SeedGroupCollector(VectorCollector):
    """Steps the envs of S single-seed :class:`VectorCollector`\\ s together (see the module docstring).

    Args:
        members (sequence of VectorCollector): one per seed, all with the same ``num_envs``,
            ``frames_per_batch``, simulator and noise configuration. Their envs, generators, noise
            sources and policies are used (not copied); their carried state becomes a view of the
            group's.
        rng (SeedRNG): the seeds' generator states (one per member).

    Keyword Args:
        batch_policy (bool): run the seeds' actors as one :class:`StackedActor` call per step when
            their structure allows (default); ``False``: one call per seed (the reference path).

    Examples:
        >>> import gymnasium as gym
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor
        >>> from torchrl_tg.collectors import VectorCollector
        >>> def member(seed):  # what a single run with this seed builds, and its generator state
        ...     torch.manual_seed(seed)
        ...     net = TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"])
        ...     actor = ProbabilisticActor(net, in_keys=["logits"], return_log_prob=True,
        ...                                distribution_class=torch.distributions.Categorical)
        ...     col = VectorCollector([lambda: gym.make("CartPole-v1")], actor, frames_per_batch=16,
        ...                           noise_std=0.01, seed=seed)
        ...     return col, torch.get_rng_state()
        >>> single, _ = member(1)
        >>> ref = single.rollout()  # the single run's first batch
        >>> (m0, r0), (m1, r1) = member(0), member(1)
        >>> group = SeedGroupCollector([m0, m1], SeedRNG([r0, r1]))
        >>> batches = group.split(group.rollout())
        >>> [b.batch_size for b in batches]
        [torch.Size([16]), torch.Size([16])]
        >>> torch.equal(batches[1]["action"], ref["action"])  # seed 1's draws are its single run's
        True
        >>> bool(torch.allclose(batches[1]["action_log_prob"], ref["action_log_prob"], atol=1e-6))
        True
        >>> single.shutdown()
        >>> group.shutdown()
    """

    def __init__(self, members: Sequence[VectorCollector], rng: SeedRNG, *, batch_policy: bool = True) -> None:
        members = list(members)
        if len(members) < 1:
            raise ValueError("SeedGroupCollector: members must not be empty.")
        if len(rng) != len(members):
            raise ValueError(f"SeedGroupCollector: {len(members)} members but {len(rng)} generator states.")
        first = members[0]
        for m in members[1:]:
            for attr in ("num_envs", "frames_per_batch", "obs_dim", "noise_dim", "discrete", "track_traj_ids",
                         "noise_distribution", "kl_ball"):
                if getattr(m, attr) != getattr(first, attr):
                    raise ValueError(f"SeedGroupCollector: members differ in {attr}.")
        self.members, self.rng = members, rng
        self.per_seed_envs = n = first.num_envs
        self.num_seeds = len(members)
        self.num_envs = n * len(members)
        self.frames_per_batch = first.frames_per_batch * len(members)
        self.total_frames = -1
        self.policy = first.policy
        self.weights_from = None
        self.noise_distribution = first.noise_distribution
        self.kl_ball = first.kl_ball
        self._noise_source = None
        self.track_traj_ids = first.track_traj_ids
        self.batched_step = first.batched_step
        self._stepper = False  # looked for on the first rollout, over all members' envs
        self._interaction = first._interaction
        self._std, self._half_width = first._std, first._half_width
        self._lean = None
        self.envs = [e for m in members for e in m.envs]
        self._adapters = [a for m in members for a in m._adapters]
        self.velocity_indices = first.velocity_indices
        self._index_np = first._index_np
        self.noise_dim = first.noise_dim
        self.discrete, self._low, self._high = first.discrete, first._low, first._high
        self.obs_dim = first.obs_dim
        self._generators = [g for m in members for g in m._generators]
        self._make_draw_buffer()
        self._seed = None
        self._frames = sum(m._frames for m in members)
        #: one batched policy call per step when the actors allow it (else one call per seed)
        self.stacked_actor = StackedActor.from_actors(members, rng) if batch_policy else None
        #: one batched adversary call per step (collection=adversarial) when the members allow it
        self.stacked_adversary = StackedAdversary.from_members(members, rng) if batch_policy else None
        self._join_state()

    # ------------------------------------------------------------------ state
    def _join_state(self) -> None:
        """Concatenates the members' carried state and makes each member's a view of it."""
        for m in self.members:
            if not m._started:
                m._reset_all()  # seeded as the single run's first rollout would
        n = self.per_seed_envs
        for name in ("_obs", "_nominal", "_noise", "_kernel_logits", "_steps", "_returns", "_traj"):
            joined = np.concatenate([getattr(m, name) for m in self.members])
            setattr(self, name, joined)
            for s, m in enumerate(self.members):
                setattr(m, name, joined[s * n : (s + 1) * n])
        self._started = True

    def _reset_all(self) -> None:
        for m in self.members:
            m._reset_all()
        self._join_state()

    def set_seed(self, seed: int | None) -> None:  # noqa: ARG002
        raise NotImplementedError("SeedGroupCollector: seed the member collectors, then build the group.")

    def _new_traj_id(self, i: int) -> int:
        return self.members[i // self.per_seed_envs]._new_traj_id(i % self.per_seed_envs)

    # ------------------------------------------------------------------ per-seed calls
    def _policy_outputs(self, obs: torch.Tensor) -> dict[Any, torch.Tensor]:
        n = self.per_seed_envs
        if self.stacked_actor is not None:
            out = self.stacked_actor(obs if n == 1 else obs.reshape(self.num_seeds, n, -1))
            return out if n == 1 else {k: v.reshape(self.num_envs, *v.shape[2:]) for k, v in out.items()}
        outs = []
        for s, m in enumerate(self.members):
            with self.rng.use(s):
                # one env per seed: unbatched, as the single run calls it
                outs.append(m._policy_outputs(obs[s] if n == 1 else obs[s * n : (s + 1) * n]))
        join = torch.stack if n == 1 else torch.cat
        return {k: join([o[k] for o in outs]) for k in outs[0] if k != "observation"}

    def _draw_noise(self, inputs_fn: Callable[[], Mapping[Any, torch.Tensor]]) -> np.ndarray | None:
        if all(m._noise_source is None for m in self.members):
            # nominal noise: one draw per env from its own generator, all envs in one buffer
            # (VectorCollector's draw over the members' generators, in the members' env order)
            return super()._draw_noise(inputs_fn)
        if self.stacked_adversary is not None:
            # the step's inputs as a plain dict: building a TensorDict per step cost more than the draw
            return noise_from_source(self.stacked_adversary, inputs_fn(), (self.num_envs, self.noise_dim),
                                     owner="SeedGroupCollector", batch="S x num_envs").numpy()
        n = self.per_seed_envs
        cache: list[TensorDictBase] = []

        def seed_td(s: int) -> TensorDictBase:
            if not cache:
                cache.append(TensorDict(dict(inputs_fn()), batch_size=[self.num_envs]))
            return cache[0][s * n : (s + 1) * n]

        outs = []
        for s, m in enumerate(self.members):
            if m._noise_source is not None:
                with self.rng.use(s):
                    outs.append(m._draw_noise(lambda s=s: seed_td(s)))
            else:
                outs.append(m._draw_noise(lambda s=s: seed_td(s)))
        if all(o is None for o in outs):
            return None
        return np.concatenate(outs)

    # ------------------------------------------------------------------ collection
    def rollout(self) -> TensorDictBase:
        """Collects one ``[S x num_envs, T]`` batch (``T = member.frames_per_batch / num_envs``)."""
        with contextlib.ExitStack() as stack:
            if self.stacked_actor is not None:
                stack.enter_context(self.stacked_actor.frozen())
            if self.stacked_adversary is not None:
                stack.enter_context(self.stacked_adversary.frozen(normalized_key=self._shared_normalized_key()))
            batch = super().rollout()
        per = self.members[0].frames_per_batch
        for m in self.members:
            m._frames += per
        return batch

    def _shared_normalized_key(self) -> Any:
        """The key of the stacked actor's outputs that holds the observation normalised by every
        seed's adversary's own normaliser: the members' noise sources name it
        (``normalized_observation_key``) and each seed's actor and adversary normaliser are one
        object; else ``None``."""
        actor, adv = self.stacked_actor, self.stacked_adversary
        if actor is None or adv is None or adv.normalizer is None:
            return None
        keys = {getattr(m._noise_source, "normalized_observation_key", None) for m in self.members}
        if len(keys) != 1 or actor._norm_keys[1] not in keys:
            return None
        if not all(a is b for a, b in zip(actor.normalizer.normalizers, adv.normalizer.normalizers, strict=True)):
            return None
        return actor._norm_keys[1]

    def split(self, batch: TensorDictBase) -> list[TensorDictBase]:
        """The S per-seed batches of a :meth:`rollout` (``[num_envs, T]``, or ``[T]`` for one env)."""
        n = self.per_seed_envs
        if n == 1:
            return [batch[s] for s in range(self.num_seeds)]
        return [batch[s * n : (s + 1) * n] for s in range(self.num_seeds)]

    def state_dict(self) -> dict[str, Any]:
        """The members' states (each the checkpoint state of a single-seed collector)."""
        return {"members": [m.state_dict() for m in self.members]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output."""
        for m, st in zip(self.members, state["members"]):
            m.load_state_dict(st)
        self._join_state()

    collector_state = state_dict
    load_collector_state = load_state_dict

    def update_policy_weights_(self, *args: Any, **kwargs: Any) -> None:
        for m in self.members:
            m.update_policy_weights_(*args, **kwargs)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_seeds={self.num_seeds}, envs_per_seed={self.per_seed_envs})"
