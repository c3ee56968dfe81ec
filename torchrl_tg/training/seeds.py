r"""Seed-vectorised training: one process trains S independent seeds at once (``num_seeds=S``).

(Over 600 lines because the group's update, its advantage recursion and its parameter stacking are one mechanism, tested as one against the single run.)

``python train.py seed=0 num_seeds=8`` trains the runs of seeds ``0..7`` (``seed + i``) together and
writes what 8 single runs would have written, one folder per seed: ``<out>/s<seed>/`` with its
``logs/``, ``checkpoints/last.pt`` and ``summary.json`` (each seed's stored config is the single
run's: ``seed=<seed>``, ``num_seeds=1``). Budgets (``collector.total_frames``, evaluation and
checkpoint intervals, ...) stay per seed, so a config means the same thing whatever S is.
Evaluation, summaries and resume read the seed folders unchanged; a seed folder resumes as a single
run, and ``resume=<out>`` resumes the whole group exactly.

How: each seed's :class:`~torchrl_tg.training.trainer.Trainer` is built by
:func:`~torchrl_tg.training.build.from_config` exactly as a single run builds it (same weights,
losses, value estimators, hooks, loggers); these are the *members* of one group Trainer
(:func:`group_trainer`: the package's one loop) whose collector and updater share the two hot loops:

- collection: :class:`~torchrl_tg.collectors.seeds.SeedGroupCollector` steps all ``S x num_envs``
  simulators in one loop; each seed draws what its single run draws (per-seed generator states,
  :class:`~torchrl_tg.collectors.seeds.SeedRNG`) and its networks run stacked with the update's;
- the minibatch update (:class:`SeedGroupUpdater`): :class:`StackedUpdate` stacks the S agents' (and adversaries') parameters
  along a leading seed dimension and runs **the run's own**
  :class:`~torchrl_tg.objectives.fused.FusedPPOObjective` once on all seeds' ``[S, B, ...]``
  minibatch rows, its heads replaced by :class:`~torchrl_tg.modules.StackedHead`\ s (one
  ``baddbmm`` per linear layer over the seeds) through ``heads=``
  (:class:`~torchrl_tg.objectives.fused.SeedHeads`); the maths exists once, and with ``heads``
  every reduction is per seed. One Adam over the stacked tensors is S independent Adams (Adam is
  elementwise); gradient-norm clipping is per seed; advantage standardisation is per seed; each
  seed's adversary has its own ``beta`` (its loss's buffer, read at every call and passed as
  ``[S, 1, 1]``, so a KL-budget controller per seed keeps working). The first implementation
  vmapped the objective (``torch.func.vmap``); the direct call is faster and gives the same bits on
  the CPU measured (docs/results/seed_batching/README.md).

Everything per batch that is not a minibatch step (reward scaling, the value estimator, the gather,
observation-normaliser updates, hooks, evaluation, logging, checkpoints) is the seed's own Trainer
code, run under that seed's generator state. ``num_seeds=1`` is the plain single run (this module is
not used), so today's numbers are unchanged (``tests/test_golden.py``).

Equivalence (``tests/test_seeds.py``, ``tests/test_stacked.py``): each seed's first batch, and its
parameters after updates, agree with its single run's to float32 rounding within measured
tolerances (batched matmuls round differently from the unbatched ones in the last bits).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from torchrl_tg.collectors.seeds import SeedGroupCollector, SeedRNG
from torchrl_tg.modules.normalization import RewardScaler
from torchrl_tg.modules.stacked import StackedHead
from torchrl_tg.objectives.fused import SeedHeads
from torchrl_tg.run_folder import seed_dirname

__all__ = ["SeedGroupUpdater", "StackedUpdate", "group_trainer", "seed_config", "seed_dirname", "seed_list"]

# ------------------------------------------------------------------------------------- config
def seed_list(cfg: Any) -> list[int]:
    """The seeds of a group: ``seed, seed + 1, ..., seed + num_seeds - 1``.

    Examples:
        >>> seed_list({"seed": 3, "num_seeds": 2})
        [3, 4]
    """
    get = cfg.get if hasattr(cfg, "get") else lambda k, d=None: getattr(cfg, k, d)
    return [int(get("seed", 0)) + i for i in range(int(get("num_seeds", 1) or 1))]


def seed_config(cfg: Any, seed: int) -> Any:
    """The single-run config of one seed of a group (``seed=seed``, ``num_seeds=1``).

    ``run_name`` gets a ``_s<seed>`` suffix when set; the progress bar is kept for the first seed only.
    """
    from omegaconf import OmegaConf, open_dict

    out = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    first = int(cfg.seed)
    with open_dict(out):
        out.seed = int(seed)
        out.num_seeds = 1
        if cfg.run_name:
            out.run_name = f"{cfg.run_name}_s{seed}"
        if seed != first:
            out.logger.progress_bar = False
        out.resume = None
    return out


def check_seed_group_config(cfg: Any) -> None:
    """Refuses, naming the field, what the seed-vectorised path does not implement (``num_seeds > 1``)."""
    from torchrl_tg.training.config import ConfigError

    def need(cond: bool, field: str, msg: str) -> None:
        if not cond:
            raise ConfigError(f"{field}: {msg} with num_seeds > 1 (seed-vectorised training)")

    need(cfg.collector.backend == "vector", "collector.backend",
         f"must be 'vector', got {cfg.collector.backend!r}")
    need(bool(cfg.algo.fused_update), "algo.fused_update", "must be true (the stacked update runs the fused objective)")
    need(str(cfg.device) == "cpu", "device", f"must be 'cpu', got {cfg.device!r}")
    if cfg.adversary.name == "tg":
        need(cfg.adversary.alternation == "simultaneous", "adversary.alternation",
             f"must be 'simultaneous', got {cfg.adversary.alternation!r}")
        need(cfg.adversary.estimate_refresh == "batch", "adversary.estimate_refresh",
             f"must be 'batch', got {cfg.adversary.estimate_refresh!r}")


# ------------------------------------------------------------------------------ stacked update
class _ObjectiveCall(nn.Module):
    """The parameters a fused objective trains, as one module (their names key the stacked tensors)."""

    def __init__(self, objective: nn.Module) -> None:
        super().__init__()
        self.policy_head = objective.policy_head
        self.value_head = objective.value_head
        if objective.adversary is not None:
            self.adversary = objective.adversary


class StackedUpdate:
    """S seeds' fused objectives as one, on parameters stacked along a leading seed dimension.

    Args:
        objectives (sequence of FusedPPOObjective): one per seed, built the same way (same
            structure); the first runs the stacked call (its loss, its heads as templates).
        optimizers (sequence of dict): each seed's ``{"agent": Adam, "adversary": Adam}``; their
            hyper-parameters and (on resume) state are taken over, and :meth:`export_optimizer_state`
            writes the stacked state back into them (for checkpoints).

    The per-seed modules keep their own parameters; :meth:`write_back` copies the stacked values
    into them (after each batch's steps), so collection, value estimation, evaluation and
    checkpoints use the per-seed modules as a single run does.

    Examples:
        >>> import torch
        >>> from torchrl_tg.training.config import compose_config
        >>> from torchrl_tg.training.factories import make_env, make_models, make_loss, make_fused_objective
        >>> from torchrl_tg.training.factories import make_optimizers
        >>> cfg = compose_config(["env=cartpole"])
        >>> objs, opts = [], []
        >>> for s in range(2):
        ...     _ = torch.manual_seed(s)
        ...     env = make_env(cfg.env, seed=s)
        ...     models = make_models(cfg.algo, cfg.adversary, cfg.env, env)
        ...     loss = make_loss(cfg.algo, cfg.adversary, models)
        ...     objs.append(make_fused_objective(cfg.algo, cfg.adversary, models, loss=loss))
        ...     opts.append(make_optimizers(cfg.optim, cfg.adversary, models))
        >>> stacked = StackedUpdate(objs, opts)
        >>> stacked.num_seeds, sorted(stacked.players)
        (2, ['agent'])
        >>> w = next(iter(stacked.params.values()))
        >>> w.shape[0]
        2
    """

    def __init__(self, objectives: list[nn.Module], optimizers: list[dict[str, torch.optim.Optimizer]]) -> None:
        if len(objectives) != len(optimizers) or not objectives:
            raise ValueError("StackedUpdate: need one optimiser dict per objective (at least one).")
        self.num_seeds = len(objectives)
        self.objectives = objectives
        self.calls = [_ObjectiveCall(o) for o in objectives]
        self.template = self.calls[0]
        self.has_adversary = objectives[0].adversary is not None
        self.players = ["agent"] + (["adversary"] if self.has_adversary else [])
        names = [n for n, _ in self.template.named_parameters()]
        per_seed = [dict(c.named_parameters()) for c in self.calls]
        for s, d in enumerate(per_seed):
            if list(d) != names:
                raise ValueError(f"StackedUpdate: seed index {s}'s objective has a different structure.")
        self.per_seed_params = per_seed
        # which player (optimiser) each parameter belongs to, checked against every seed's optimisers
        owner: dict[str, str] = {}
        for s, opts in enumerate(optimizers):
            ids = {k: {id(p) for g in o.param_groups for p in g["params"]} for k, o in opts.items()}
            for n in names:
                p = per_seed[s][n]
                where = [k for k, v in ids.items() if id(p) in v]
                if not where:
                    if p.requires_grad:
                        raise ValueError(f"StackedUpdate: parameter {n} is in no optimiser of seed index {s}.")
                    continue
                if owner.setdefault(n, where[0]) != where[0]:
                    raise ValueError(f"StackedUpdate: parameter {n} belongs to different optimisers across seeds.")
            for k, v in ids.items():
                trained = {id(per_seed[s][n]) for n in names}
                if not v <= trained:
                    raise ValueError(
                        f"StackedUpdate: the {k!r} optimiser of seed index {s} holds parameters the fused "
                        "objective does not use (the stacked update would not train them)."
                    )
        self.owner = owner
        self.params = {
            n: torch.stack([d[n].detach() for d in per_seed]).requires_grad_(per_seed[0][n].requires_grad)
            for n in names
        }
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        for k in self.players:
            ref = optimizers[0][k]
            g = ref.param_groups[0]
            kwargs = {a: g[a] for a in ("lr", "betas", "eps", "weight_decay", "amsgrad") if a in g}
            for flag in ("fused", "foreach"):
                if g.get(flag) is not None:
                    kwargs[flag] = g[flag]
            self.optimizers[k] = type(ref)([self.params[n] for n in names if owner.get(n) == k], **kwargs)
        self.seed_optimizers = optimizers
        self._import_optimizer_state()
        self._has_beta = "beta" in self.objectives[0].loss._buffers
        o0 = objectives[0]
        self.heads = SeedHeads(
            policy_head=StackedHead(o0.policy_head, self.params, "policy_head."),
            value_head=StackedHead(o0.value_head, self.params, "value_head."),
            adversary_network=StackedHead(o0.adversary.network, self.params, "adversary.network.")
            if self.has_adversary else None,
        )
        self._seed_rows = torch.arange(self.num_seeds).unsqueeze(1)  # [S, 1], for the minibatch gather
        self._per_batch_keys = o0.per_batch_keys

    def betas(self) -> torch.Tensor | None:
        """Each seed's current ``loss.beta`` (read at every call), ``[S]``; ``None`` without one."""
        if not self._has_beta:
            return None
        return torch.stack([o.loss.beta.reshape(()) for o in self.objectives])

    def rows(self, data: dict[str, torch.Tensor], idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """Rows ``idx`` ``[S, B]`` of every seed's per-sample entries of ``data`` ``[S, n, ...]``
        (per-batch entries as they are): :meth:`FusedPPOObjective.minibatch` for all seeds, one
        indexing per entry."""
        per_batch, seed_rows = self._per_batch_keys, self._seed_rows
        return {k: v if k in per_batch else v[seed_rows, idx] for k, v in data.items()}

    def losses(self, data: dict[str, torch.Tensor], idx: torch.Tensor | None, mode: str) -> dict[str, torch.Tensor]:
        """The objective's outputs per seed (each ``[S]``) on minibatch rows ``idx`` ``[S, B]``.

        ``mode``: ``"agent"`` (no adversary term), ``"joint"`` (both players) or ``"adversary"``
        (``loss_adversary`` and its diagnostics only). ``idx=None``: ``data`` holds the rows
        already (:meth:`rows`).

        The first seed's objective runs once on the ``[S, B, ...]`` rows with the stacked heads
        (:attr:`heads`), reducing per seed, with each seed's ``beta`` (``[S, 1, 1]``) in its
        loss's buffer for the call.
        """
        rows = data if idx is None else self.rows(data, idx)
        objective, loss = self.objectives[0], self.objectives[0].loss
        betas = self.betas()
        saved = loss._buffers.get("beta")
        if betas is not None:
            loss._buffers["beta"] = betas.reshape(-1, 1, 1)  # for loss.adversary_surrogate
        try:
            if mode == "adversary":
                return objective.adversary_loss(rows, None, heads=self.heads)
            return objective(rows, None, with_adversary=mode == "joint", heads=self.heads)
        finally:
            if betas is not None:
                loss._buffers["beta"] = saved

    # ----------------------------------------------------------------------------- gradients
    def clip_grad_norm_(self, player: str, max_norm: float) -> torch.Tensor:
        """Per-seed ``clip_grad_norm_`` over that seed's slices of the player's gradients; norms ``[S]``."""
        grads = [p.grad for g in self.optimizers[player].param_groups for p in g["params"] if p.grad is not None]
        S = self.num_seeds
        norms = torch.stack([torch.linalg.vector_norm(g.reshape(S, -1), dim=1) for g in grads])
        total = torch.linalg.vector_norm(norms, dim=0)
        coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(coef.reshape(S, *([1] * (g.ndim - 1))))
        return total

    # ---------------------------------------------------------------------------- state sync
    @torch.no_grad()
    def write_back(self) -> None:
        """Copies the stacked parameters into each seed's own modules."""
        for n, stacked in self.params.items():
            for s, d in enumerate(self.per_seed_params):
                d[n].copy_(stacked[s])

    def set_lr(self, player: str, lr: float) -> None:
        for g in self.optimizers[player].param_groups:
            g["lr"] = lr

    def _pairs(self, player: str, s: int):
        for n, stacked in self.params.items():
            if self.owner.get(n) == player:
                yield stacked, self.per_seed_params[s][n]

    def export_optimizer_state(self, s: int) -> None:
        """Writes seed ``s``'s slice of the stacked optimiser state into its own optimisers."""
        for player in self.players:
            opt, own = self.optimizers[player], self.seed_optimizers[s][player]
            for g_own, g in zip(own.param_groups, opt.param_groups):
                g_own["lr"] = g["lr"]
            for stacked, p in self._pairs(player, s):
                st = opt.state.get(stacked)
                if not st:
                    continue
                own.state[p] = {
                    k: (v[s].clone() if torch.is_tensor(v) and v.shape == stacked.shape else
                        (v.clone() if torch.is_tensor(v) else v))
                    for k, v in st.items()
                }

    def _import_optimizer_state(self) -> None:
        """Stacks the seeds' optimiser states (a resumed group), refusing seeds at different steps."""
        for player in self.players:
            opt = self.optimizers[player]
            for n, stacked in self.params.items():
                if self.owner.get(n) != player:
                    continue
                states = [self.seed_optimizers[s][player].state.get(self.per_seed_params[s][n])
                          for s in range(self.num_seeds)]
                if not any(states):
                    continue
                if not all(states):
                    raise ValueError("StackedUpdate: some seeds have optimiser state and others none.")
                st = {}
                for k, v in states[0].items():
                    if torch.is_tensor(v) and v.shape == self.per_seed_params[0][n].shape:
                        st[k] = torch.stack([x[k] for x in states]).to(stacked.dtype)
                    else:
                        if any(not torch.equal(torch.as_tensor(x[k]), torch.as_tensor(v)) for x in states):
                            raise ValueError(f"StackedUpdate: the seeds' optimisers differ in {k!r} (resume "
                                             "them from checkpoints of the same group)")
                        st[k] = v.clone() if torch.is_tensor(v) else v
                opt.state[stacked] = st


# ------------------------------------------------------------------------------ group trainer
class _SeedRow(Mapping):
    """Seed ``s``'s entries of the stacked minibatch outputs, indexed when read.

    ``after_minibatch`` hooks get it in place of a single run's output dict; they read one or two
    entries (the KL budget reads ``kl``), so indexing all of them for every seed and minibatch is
    skipped.
    """

    def __init__(self, out: dict[str, torch.Tensor], s: int) -> None:
        self._out, self._s = out, s

    def __getitem__(self, key: str) -> torch.Tensor:
        return self._out[key][self._s]

    def __iter__(self):
        return iter(self._out)

    def __len__(self) -> int:
        return len(self._out)


class GroupAdvantage:
    """TorchRL's GAE for all seeds of a group at once: one recursion over the seeds' stacked batches.

    Why: the single run's estimator is TorchRL's ``GAE`` (``vectorized=None``: the loop form of
    ``generalized_advantage_estimate``), a Python loop over the batch's ``T`` steps whose cost
    hardly depends on the batch's width, so per seed it was a visible share of a group's batch
    (``docs/results/overheads.md``). The recursion is elementwise across rows,
    so one call on ``[S, *B, T]`` gives each seed the bits of its own call. The values still
    come from each seed's own critic, through the estimator's own value-network call
    (``_call_value_nets``, as ``GAE.forward`` makes it). ``tests/test_seeds.py`` checks every key
    of every seed's prepared batch against the seed's own ``value_estimator(batch)``, bitwise.

    :meth:`from_estimators` returns ``None`` for anything else (the seeds then run their own
    estimators): another estimator class (TG's ratio-weighted GAE), shifted or chunked value
    calls, ``average_gae`` (a normalisation over the whole batch would mix the seeds), or seeds
    whose ``gamma``, ``lmbda``, keys or flags differ.
    """

    def __init__(self, estimators: list[Any], joint: Any) -> None:
        self.estimators, self.joint = estimators, joint
        self.keys = estimators[0].tensor_keys

    @staticmethod
    def _signature(ve: Any) -> tuple:
        return (float(ve.gamma), float(ve.lmbda), ve.vectorized, ve.auto_reset_env, ve.vmap_randomness,
                tuple(sorted(ve.tensor_keys.__dict__.items())), tuple(ve.value_network.in_keys))

    @classmethod
    def from_estimators(cls, estimators: list[Any]) -> GroupAdvantage | None:
        """The group's estimator for the seeds' value estimators (``loss.value_estimator``), or ``None``."""
        from torchrl.objectives.value import GAE

        for ve in estimators:
            if (type(ve) is not GAE or ve.value_network is None or ve.shifted or ve.average_gae
                    or ve.deactivate_vmap or ve.value_chunk_size is not None or ve.num_chunks is not None
                    or ve.time_dim is not None or ve.skip_existing):
                return None
        sig = cls._signature(estimators[0])
        if any(cls._signature(ve) != sig for ve in estimators[1:]):
            return None
        ve = estimators[0]
        # the same recursion on values already in the data (value_network=None: GAE.forward reads them)
        joint = GAE(gamma=ve.gamma.clone(), lmbda=ve.lmbda.clone(), value_network=None, differentiable=False,
                    vectorized=ve.vectorized, auto_reset_env=ve.auto_reset_env)
        joint.set_keys(**ve.tensor_keys.__dict__)
        return cls(estimators, joint)

    @torch.no_grad()
    def __call__(self, batches: list[Any]) -> None:
        """Writes each seed's values, advantages and value targets into its batch (in place)."""
        from tensordict import TensorDict

        k = self.keys
        if any(b.names[-1] == "time" or k.steps_to_next_obs in b.keys() or "is_init" in b.keys()
               for b in batches):
            for ve, b in zip(self.estimators, batches):  # what the joint call does not cover
                ve(b)
            return
        values, next_values = [], []
        for ve, b in zip(self.estimators, batches):
            value, next_value, _ = ve._call_value_nets(
                data=b, params=None, next_params=None, single_call=False, value_key=k.value,
                detach_next=True, vmap_randomness=ve.vmap_randomness)
            values.append(value)
            next_values.append(next_value)
        nxt = {key: torch.stack([b.get(("next", key)) for b in batches])
               for key in (k.reward, k.done, k.terminated, *(("truncated",) if self.joint.auto_reset_env else ()))}
        nxt[k.value] = torch.stack(next_values)
        joint = TensorDict({k.value: torch.stack(values), "next": nxt},
                           batch_size=[len(batches), *batches[0].batch_size])
        self.joint(joint)
        advantage, target = joint.get(k.advantage), joint.get(k.value_target)
        for s, b in enumerate(batches):
            b.set(k.advantage, advantage[s])
            b.set(k.value_target, target[s])


class SeedGroupUpdater:
    """A seed group's updater: each seed's prepare, then one stacked minibatch loop for all seeds.

    Args:
        members (list of Trainer): one per seed, each built by
            :func:`~torchrl_tg.training.build.from_config` for its seed, with a
            :class:`~torchrl_tg.collectors.VectorCollector` and a
            :class:`~torchrl_tg.training.trainer.FusedUpdater`.
        rng (SeedRNG): each seed's generator state at the start of training.

    Plugged into the one :class:`~torchrl_tg.training.trainer.Trainer` loop with a
    :class:`SeedGroupCollector` (:func:`group_trainer`), per batch it: splits the group's rollout
    into the seeds' batches and does each member's bookkeeping
    (:meth:`~torchrl_tg.training.trainer.Trainer.record_batch`); prepares them (one reward-scaling
    and one advantage recursion for all seeds where they apply); runs one :class:`StackedUpdate`
    minibatch loop for all seeds; and ends each member's step with its own metrics and hooks.
    Everything per seed runs under that seed's generator state (:class:`SeedRNG`).
    """

    def __init__(self, members: list[Any], rng: SeedRNG) -> None:
        from torchrl_tg.training.trainer import FusedUpdater

        if len(members) != len(rng):
            raise ValueError("SeedGroupUpdater: one generator state per member.")
        t0 = members[0]
        for t in members:
            if not isinstance(t.updater, FusedUpdater):
                raise ValueError("SeedGroupUpdater: every member needs a FusedUpdater (algo.fused_update=true).")
            if t.alternation != "simultaneous" or t.refresh_estimates_every != "batch":
                raise ValueError("SeedGroupUpdater: only alternation='simultaneous' with refresh_estimates='batch'.")
            for attr in ("num_epochs", "minibatch_size", "max_grad_norm", "total_frames", "frames", "schedule"):
                if getattr(t, attr) != getattr(t0, attr):
                    raise ValueError(f"SeedGroupUpdater: the members differ in {attr}.")
        self.members, self.rng = members, rng
        self.num_seeds = len(members)
        self.stacked = StackedUpdate([t.updater.objective for t in members], [t.optimizers for t in members])
        #: one advantage recursion for all seeds where the estimators allow it (else per seed)
        self.advantage = GroupAdvantage.from_estimators([t.loss.value_estimator for t in members])
        for s, t in enumerate(members):
            save = t.save_fn
            if save is not None:
                t.save_fn = self._saver(s, save)

    def _saver(self, s: int, save):
        def fn(trainer: Any) -> None:
            self.stacked.export_optimizer_state(s)
            save(trainer)

        return fn

    # ---------------------------------------------------------------- the trainer's protocol
    def collected(self, trainer: Any, batch: Any) -> list[Any]:
        """The seeds' batches of the group's rollout, each recorded by its member."""
        parts = []
        for s, (t, part) in enumerate(zip(self.members, trainer.collector.split(batch))):
            with self.rng.use(s):
                part = part.to(t.device)
                t.record_batch(part)
            parts.append(part)
        trainer.frames, trainer.iteration = self.members[0].frames, self.members[0].iteration
        return parts

    def prepare(self, trainer: Any, batches: list[Any]) -> list[Any]:  # noqa: ARG002
        """Each seed's ``Trainer.prepare``, with one reward-scaling recursion for all seeds
        (``RewardScaler.scale_together``) and one advantage recursion where :class:`GroupAdvantage`
        applies: each seed's bits are those of its own ``prepare``."""
        scalers = [t.reward_scaler for t in self.members]
        joint_scaling = all(sc is not None for sc in scalers)
        if joint_scaling:
            rewards = RewardScaler.scale_together(scalers, [b.get(("next", "reward")) for b in batches],
                                                  [b.get(("next", "done")) for b in batches])
            for b, r in zip(batches, rewards):
                b.set(("next", "reward"), r)
        for s, (t, b) in enumerate(zip(self.members, batches)):
            with self.rng.use(s):
                t.prepare(b, scale_rewards=not joint_scaling, estimate=self.advantage is None)
        if self.advantage is not None:
            self.advantage(batches)
        return batches

    def update(self, trainer: Any, batches: list[Any]) -> list[dict[str, float]]:  # noqa: ARG002
        """Every seed's epochs of minibatch steps, in one loop; the per-seed means of the outputs."""
        members, rng, stacked = self.members, self.rng, self.stacked
        S, t0 = self.num_seeds, members[0]
        for s, t in enumerate(members):
            with rng.use(s):
                t.run_hooks("before_update")
        datas = [t.updater.gather(b.reshape(-1)) for t, b in zip(members, batches)]
        data = {k: torch.stack([d[k] for d in datas]) for k in datas[0]}
        n = batches[0].numel()
        perms = []
        for s in range(S):
            with rng.use(s):  # the single run's per-epoch permutations, in its order
                perms.append(torch.stack([torch.randperm(n) for _ in range(t0.num_epochs)]))
        perms = torch.stack(perms)  # [S, epochs, n]
        schedule = t0.schedule
        extra_steps = schedule.extra_adversary_steps
        opts = stacked.optimizers
        stacked.set_lr("agent", t0.optimizers["agent"].param_groups[0]["lr"])
        with_hooks = [bool(t.hooks("after_minibatch")) for t in members]
        sums: dict[str, torch.Tensor] = {}
        counts: dict[str, int] = {}
        grad_norm_sum = None
        n_updates = 0
        per_batch = stacked._per_batch_keys
        for epoch in range(t0.num_epochs):
            # the epoch's permutation applied once; its minibatches are then slices (the single
            # run's rows perm[start:end], without a gather per minibatch)
            shuffled = stacked.rows(data, perms[:, epoch])
            for start in range(0, n, t0.minibatch_size):
                rows = {k: v if k in per_batch else v[:, start : start + t0.minibatch_size]
                        for k, v in shuffled.items()}
                turn = schedule.adversary_turn(n_updates)
                out = stacked.losses(rows, None, "joint" if turn else "agent")
                for opt in opts.values():
                    opt.zero_grad(set_to_none=True)
                sum(v for k, v in out.items() if k.startswith("loss_")).sum().backward()
                if t0.max_grad_norm is not None:
                    norm = stacked.clip_grad_norm_("agent", t0.max_grad_norm)
                    grad_norm_sum = norm if grad_norm_sum is None else grad_norm_sum + norm
                opts["agent"].step()
                if turn:
                    opts["adversary"].step()
                    for _extra in range(extra_steps):
                        opts["adversary"].zero_grad(set_to_none=True)
                        stacked.losses(rows, None, "adversary")["loss_adversary"].sum().backward()
                        opts["adversary"].step()
                n_updates += 1
                for k, v in out.items():
                    if v.dim() == 1:  # a scalar per seed
                        v = v.detach().double()
                        sums[k] = v if k not in sums else sums[k] + v
                        counts[k] = counts.get(k, 0) + 1
                if any(with_hooks):
                    for s, t in enumerate(members):
                        if with_hooks[s]:
                            t.run_hooks("after_minibatch", t, _SeedRow(out, s), turn)
        stacked.write_back()
        results = []
        for s, (t, b) in enumerate(zip(members, batches)):
            t.update_observation_statistics(b)
            means = {k: float(sums[k][s]) / counts[k] for k in sums}
            if grad_norm_sum is not None:
                means["grad_norm"] = float(grad_norm_sum[s]) / n_updates
            t.check_finite(means)
            results.append(means)
        return results

    def finish(self, trainer: Any, batches: list[Any], losses: list[dict[str, float]], collect_s: float,  # noqa: ARG002
               update_s: float) -> list[dict[str, float]]:
        """Each member's end of step (its metrics and hooks), with the group's frames/s."""
        out = []
        for s, (t, b) in enumerate(zip(self.members, batches)):
            with self.rng.use(s):
                fps = b.numel() / max(collect_s + update_s, 1e-9)  # this seed's frames
                out.append(t.finish_step(b, losses[s], collect_s, update_s,
                                         extra={"time/group_fps": self.num_seeds * fps}))
        return out

    def save(self, trainer: Any) -> None:  # noqa: ARG002
        """Every member's checkpoint (its slice of the stacked optimiser state first)."""
        for s, t in enumerate(self.members):
            with self.rng.use(s):
                t.save()


def group_trainer(members: list[Any], rng: SeedRNG) -> Any:
    """The one :class:`~torchrl_tg.training.trainer.Trainer` loop over a seed group's members.

    Its collector is a :class:`SeedGroupCollector` over the members' collectors, its updater a
    :class:`SeedGroupUpdater`; budgets and schedule are the members' (the same for every seed).
    """
    from torchrl_tg.training.trainer import Trainer

    t0 = members[0]
    collector = SeedGroupCollector([t.collector for t in members], rng)
    updater = SeedGroupUpdater(members, rng)
    return Trainer(collector, t0.loss, updater.stacked.optimizers, total_frames=t0.total_frames,
                   num_epochs=t0.num_epochs, minibatch_size=t0.minibatch_size, updater=updater,
                   schedule=t0.schedule, max_grad_norm=t0.max_grad_norm, frames=t0.frames,
                   iteration=t0.iteration, stop_after_frames=t0.stop_after_frames, members=members)
