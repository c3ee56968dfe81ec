"""Group evaluation: the deterministic episodes of many agents stepped as one batch of envs.

The agents of one experiment (same config, different seeds;
:func:`~torchrl_tg.evaluation.experiments.experiment_key`) meet the same
episode seeds in every condition (common random numbers). :func:`run_group_episodes` runs every
(agent, episode) of one condition through one pool of gymnasium envs (:class:`EnvPool`, built once
per group and reused by every condition), stepped together: ``Hopper``, ``Walker2d``,
``HalfCheetah``, ``Ant``, ``InvertedPendulum`` and ``Reacher`` (v4, v5) through
:class:`~torchrl_tg.envs.batched_step.BatchedMujocoStep` (the env's step Python once for all envs,
bitwise ``env.step``), others one ``env.step`` each. An env whose episode ends starts the next
pending (agent, episode) at once, and the batched step steps the envs of running episodes only
(an idle env is reset before its next episode).

**What equals what.** Every episode equals, bit for bit, the per-policy path's
(:func:`~torchrl_tg.evaluation.evaluate.run_episodes` on its chunk of
:data:`~torchrl_tg.evaluation.evaluate.EPISODE_CHUNK` episodes): same return, same length. By
construction, not by a tolerance:

- the policy: episode ``i`` of an agent is computed in that agent's own actor (its
  :class:`~torchrl_tg.collectors.policy.LeanPolicy`, at the mean action) on a
  ``[EPISODE_CHUNK, obs_dim]`` input holding the episode's observation in row ``i % EPISODE_CHUNK``,
  as the per-policy path computes it (a GEMM's rounding can depend on its number of rows and a row's
  position; a row's result does not depend on the other rows' values). The stacked seed-group
  forward (:class:`~torchrl_tg.modules.stacked.StackedHead`, one ``baddbmm`` per layer) can be
  bitwise with ``nn.Linear`` on some machines (``docs/results/evaluation_speed/``), but that is a
  property of the BLAS kernels, not a guarantee; the policy is a few
  percent of a step here (``docs/results/evaluation_speed/``), the env stepping and its Python are
  what batching saves;
- the env: each episode starts from ``env.reset(seed=s)`` then ``env.reset()``, as the
  per-policy collector seeds and starts an env; a pool env reused for another episode or condition
  is reset the same way (MuJoCo's ``mj_resetData``; a parameter shift writes the nominal model back
  on exit); the batched step is bitwise ``env.step`` (``tests/test_batched_step.py``);
- the noise: each episode's draws come from its own ``torch.Generator`` seeded with its episode
  seed, one draw per step (:func:`~torchrl_tg.envs.noise.draw_velocity_noise_rows`), applied as
  the collector applies it; a noise source (an attacker) is called per (agent, chunk) on that
  chunk's ``[EPISODE_CHUNK]`` step inputs under its own generator state, seeded as the per-policy
  path seeds torch for that chunk;
- the return: the float32 rewards summed in float64 in windows of ``min(max_steps, 100)`` steps
  (the per-policy path's rollout length), in the same order.

``tests/test_group_evaluation.py`` checks every (agent, condition, episode) against the per-policy
path for exact equality (Hopper with noise, std 0, a parameter shift and an attacker's noise source;
CartPole; resumed subsets, refills and a rebuilt batched step).

Velocity noise ``gaussian``, ``uniform`` and ``none`` are covered (:func:`supports`); other noise
distributions (``kl_ball``'s per-episode kernels) go through the per-policy path.

Examples:
    >>> from omegaconf import OmegaConf
    >>> from torchrl_tg.evaluation.group_episodes import supports
    >>> supports(OmegaConf.create({"noise": {"distribution": "uniform"}}))
    True
    >>> supports(OmegaConf.create({"noise": {"distribution": "kl_ball"}}))
    False
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type
from torch import nn

from torchrl_tg.collectors.policy import LeanPolicy
from torchrl_tg.collectors.seeds import SeedRNG
from torchrl_tg.envs.batched_step import BatchedMujocoStep
from torchrl_tg.envs.noise import (
    check_noise_config,
    draw_velocity_noise_rows,
    noise_from_source,
    noise_scales,
    perturb_velocity,
    velocity_index,
)
from torchrl_tg.envs.simulators import MujocoAdapter, find_simulator

__all__ = ["EnvPool", "GroupResult", "run_group_episodes", "supports"]

#: the noise distributions the group path draws itself
DISTRIBUTIONS = ("gaussian", "uniform", "none")
#: the per-policy path's rollout length cap: its rewards are summed in windows of min(max_steps, this)
ROLLOUT_STEPS = 100


def supports(env_cfg: Any) -> bool:
    """Whether :func:`run_group_episodes` draws ``env_cfg``'s velocity noise itself."""
    return str(env_cfg.noise.distribution) in DISTRIBUTIONS


class EnvPool:
    """Gymnasium envs of one id (``gym.make(id, max_episode_steps=...)``), built on demand and reused.

    Args:
        env_cfg: an env config (``id``, ``max_episode_steps``).
    """

    def __init__(self, env_cfg: Any) -> None:
        import gymnasium as gym

        kwargs = {}
        if env_cfg.max_episode_steps is not None:
            kwargs["max_episode_steps"] = int(env_cfg.max_episode_steps)
        self.key = (str(env_cfg.id), kwargs.get("max_episode_steps"))
        self._make = functools.partial(gym.make, str(env_cfg.id), **kwargs)
        self.envs: list[Any] = []

    def take(self, n: int) -> list[Any]:
        """The first ``n`` envs (built when missing)."""
        while len(self.envs) < n:
            self.envs.append(self._make())
        return self.envs[:n]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []


@dataclass
class GroupResult:
    """What :func:`run_group_episodes` returns."""

    #: per agent: episode index -> (return, length)
    episodes: list[dict[int, tuple[float, int]]]
    #: episode steps counted (the sum of the lengths)
    steps: int = 0
    #: simulator steps taken (steps plus the envs stepped idle while the last episodes ran)
    env_steps: int = 0
    #: envs in the pool after the block
    envs: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def _policy(actor: nn.Module, *, full: bool = False) -> Callable[[torch.Tensor], dict[Any, torch.Tensor]]:
    """The actor at its mean action, called as the per-policy collector calls it.

    For an ``IndependentNormal`` actor (the project's continuous actor) and ``full=False`` the
    distribution is not built: its deterministic sample is its ``loc`` tensor, which the actor's
    modules compute (the same ops on the same input: the same bits; building the distribution and
    its ``log_prob`` cost as much as the env step for small groups); for the project's Gaussian
    actor as one plan built once (:meth:`~torchrl_tg.collectors.policy.LeanPolicy.mean_action_plan`:
    no module calls per step, a fifth of a 15-agent Hopper evaluation before). ``full=True`` (a noise source
    reads the policy's outputs) returns every output.
    """
    from torchrl.modules.distributions import IndependentNormal

    lean = LeanPolicy.from_actor(actor)
    if lean is not None:
        plan = None if full else lean.mean_action_plan()
        if plan is not None:  # the project's Gaussian actor: weights fixed for the evaluation
            return lambda obs: {"action": plan(obs)}
        if not full and lean._prob.distribution_class is IndependentNormal and not lean._dist_kwargs:
            steps, loc_key = lean._steps, lean._dist_in_keys[0]

            def mean_action(obs: torch.Tensor) -> dict[Any, torch.Tensor]:
                values = {"observation": obs}
                for step in steps:
                    step(values)
                return {"action": values[loc_key]}

            return mean_action
        return lambda obs: lean({"observation": obs}, InteractionType.DETERMINISTIC)

    def call(obs: torch.Tensor) -> dict[Any, torch.Tensor]:
        td = TensorDict({"observation": obs}, batch_size=obs.shape[:-1])
        with set_interaction_type(InteractionType.DETERMINISTIC):
            td = actor(td)
        return {k: td.get(k) for k in td.keys(True, True) if k != "observation"}

    return call


class _MeanActions:
    """Every agent's mean action for a whole step at once, where each agent's actor is the
    project's Gaussian actor (:meth:`~torchrl_tg.collectors.policy.LeanPolicy.mean_action_parts`):
    the bits of calling each agent's plan on its ``[chunk, obs_dim]`` slot inputs, with less Python
    per agent and step.

    The normalisation ``((obs - mean) / std).clamp(-clip, clip)`` is elementwise float32
    arithmetic (correctly rounded in numpy as in torch), so it runs once in numpy over every
    active row with each row's agent's statistics; each (agent, chunk) slot's normalised
    ``[chunk, obs_dim]`` input lives in one torch-allocated buffer (64-byte aligned rows of slots,
    as a fresh tensor is); the actions are gathered and clamped once for all rows.

    The MLP runs per slot, on that slot's view, as the per-policy path runs it, or, once checked,
    as one stacked forward over the live slots (``baddbmm`` per layer,
    :func:`~torchrl_tg.modules.stacked.stack_layer_plans`): on the first step with ``S`` live slots
    both run and the stacked outputs are used from then on only if every bit equals the per-slot
    ones (one difference turns the stacked forward off for the block). Why a check and not a
    proof: a GEMM's order of additions is its BLAS kernel's choice, made from the shapes (so one
    check per shape), not promised by torch. Elementwise activations take the same vector path in
    both only when no input ends in a scalar tail (torch's vectorised loops finish a tensor's last
    ``< 2 x`` SIMD-width elements with the scalar function), so the stacked forward is used only
    when every hidden layer's ``chunk x width`` is a multiple of 64 elements. On 15 HalfCheetah
    agents it made the group path ~1.04x cheaper (``docs/results/evaluation_speed/``).
    """

    #: a slot's activation inputs must be a multiple of this many elements (no scalar tail)
    TAIL_FREE = 64

    def __init__(self, parts, slots: int, chunk: int, obs_dim: int, act_dim: int, rows: int) -> None:
        from torchrl_tg.modules.stacked import stack_layer_plans

        self.loc = [p[3] for p in parts]
        self._stacked = stack_layer_plans([p[4] for p in parts]) if chunk > 1 else None
        features = obs_dim  # the width of the previous layer's output
        for _fn, _, w in self._stacked or ():
            if w is not None:
                features = w.shape[1]
            elif (chunk * features) % self.TAIL_FREE:  # an activation whose input would end in a tail
                self._stacked = None
                break
        self._checked: set[int] = set()  # numbers of live slots whose stacked forward gave the per-slot bits
        self._plan_key: tuple[int, ...] | None = None
        self._plan: list[tuple] = []
        self.mean = np.stack([p[0].numpy() for p in parts])
        self.std = np.stack([p[1].numpy() for p in parts])
        clips = {p[2] for p in parts}
        self.clip = clips.pop() if len(clips) == 1 else np.array([p[2] for p in parts], np.float32)
        self.chunk, self.obs_dim = chunk, obs_dim
        width = -(-chunk * obs_dim // 16) * 16  # 16 float32 = 64 bytes
        self._buffer = torch.zeros((slots, width), dtype=torch.float32)
        self._flat = self._buffer.numpy()
        self.views = [self._buffer[k, : chunk * obs_dim].view(chunk, obs_dim) for k in range(slots)]
        if chunk == 1:
            self.views = [v[0] for v in self.views]  # the per-policy path's unbatched input
        self.actions = np.zeros((slots, chunk, act_dim), np.float32)
        self.row_slot = np.zeros(rows, np.int64)
        self.row_col = np.zeros((rows, obs_dim), np.int64)  # a row's columns in its slot's buffer
        self.row_pos = np.zeros(rows, np.int64)
        self.row_agent = np.zeros(rows, np.int64)
        self._cols = np.arange(obs_dim)

    def start(self, r: int, agent: int, slot: int, pos: int) -> None:
        self.row_slot[r], self.row_pos[r], self.row_agent[r] = slot, pos, agent
        self.row_col[r] = pos * self.obs_dim + self._cols

    def __call__(self, obs: np.ndarray, active: np.ndarray, slots: list[tuple[int, int]]) -> np.ndarray:
        """The ``[len(active), act_dim]`` mean actions of the rows ``active`` (``slots``: the
        (agent, slot) pairs serving them)."""
        agent = self.row_agent[active]
        h = (obs[active] - self.mean[agent]) / self.std[agent]
        clip = self.clip
        if isinstance(clip, np.ndarray):  # (an infinite clip clips nothing, as no clamp)
            c = clip[agent][:, None]
            np.clip(h, -c, c, out=h)
        elif math.isfinite(clip):
            np.clip(h, -clip, clip, out=h)
        rs = self.row_slot[active]
        self._flat[rs[:, None], self.row_col[active]] = h
        n = len(slots)
        if self._stacked is not None and n > 1:
            ks = [k for _, k in slots]
            out = self._stacked_forward(tuple(a for a, _ in slots), ks)
            if n in self._checked:
                self.actions[ks] = out
                return self.actions[rs, self.row_pos[active]]
            self._per_slot(slots)
            if np.array_equal(out.view(np.uint32), self.actions[ks].view(np.uint32)):
                self._checked.add(n)
            else:
                self._stacked = None
            return self.actions[rs, self.row_pos[active]]
        self._per_slot(slots)
        return self.actions[rs, self.row_pos[active]]

    def _per_slot(self, slots: list[tuple[int, int]]) -> None:
        for a, k in slots:
            loc = self.loc[a](self.views[k])
            self.actions[k] = loc.numpy() if self.chunk > 1 else loc.numpy()[None]

    def _stacked_forward(self, agents: tuple[int, ...], ks: list[int]) -> np.ndarray:
        """The ``[len(ks), chunk, act_dim]`` locs of the slots ``ks`` (agents ``agents``), stacked."""
        from torchrl_tg.modules.stacked import run_stacked_layers

        if agents != self._plan_key:  # the live slots' agents change only when episodes end
            idx = torch.tensor(agents)
            self._plan = [(fn, None, None) if fn is not None else (None, b[idx], w[idx].transpose(1, 2))
                          for fn, b, w in self._stacked]
            self._plan_key = agents
        x = self._buffer[ks, : self.chunk * self.obs_dim].view(len(ks), self.chunk, self.obs_dim)
        return run_stacked_layers(self._plan, x).numpy()


def _returns(rewards: np.ndarray, block: int) -> float:
    """The per-policy path's sum: float64 windows of ``block`` steps, added in order."""
    total = np.zeros(1, np.float64)
    r = rewards.astype(np.float64)
    for start in range(0, len(r), block):
        total[0] += r[start:start + block].sum()
    return float(total[0])


@torch.no_grad()
def run_group_episodes(
    env_cfg: Any,
    actors: Sequence[nn.Module],
    episodes: Sequence[Sequence[int]],
    seed_of: Callable[[int], int],
    *,
    max_steps: int,
    chunk: int = 10,
    shift: Callable[[Any], Any] | None = None,
    noise_sources: Sequence[Callable | None] | None = None,
    pool: EnvPool | None = None,
    max_envs: int = 128,
) -> GroupResult:
    """``(return, length)`` of every agent's episodes, stepped as one batch (see the module docstring).

    Args:
        env_cfg: the condition's env config (id, ``max_episode_steps``, noise; shared by the agents).
        actors: one actor per agent (``ProbabilisticActor``), run at the mean action.
        episodes: per agent, the episode indices to run (any subset: a resumed evaluation's).
        seed_of: episode index -> episode seed (the same for every agent).

    Keyword Args:
        max_steps (int): the longest episode counted.
        chunk (int): the per-policy path's episodes per batch (its policy input has this many rows).
        shift (callable, optional): ``gym_env -> context manager`` entered for every env of the
            block (a :class:`~torchrl_tg.evaluation.parameter_shift.ParameterShift`).
        noise_sources (sequence, optional): per agent, a noise source (an attacker's
            ``noise_source()``) replacing the nominal draw, or ``None``: called once per step and
            (agent, chunk) on that chunk's ``[chunk]`` step inputs, with torch's generator holding
            that chunk's own state (first seeded with the chunk's first episode seed).
        pool (EnvPool, optional): the envs to use (kept open for the next block); default: a new
            pool, closed at the end.
        max_envs (int): the most envs stepped at once.
    """
    S = len(actors)
    if len(episodes) != S:
        raise ValueError(f"run_group_episodes: {len(episodes)} episode lists for {S} actors")
    if noise_sources is not None and len(noise_sources) != S:
        raise ValueError(f"run_group_episodes: {len(noise_sources)} noise sources for {S} actors")
    noise = env_cfg.noise
    if not supports(env_cfg):
        raise ValueError(f"run_group_episodes: noise distribution {noise.distribution!r} is not drawn here; "
                         f"expected one of {DISTRIBUTIONS} (use evaluate.run_episodes)")
    std = check_noise_config(noise.std, noise.distribution, owner="run_group_episodes")
    distribution = str(noise.distribution)
    sources = list(noise_sources) if noise_sources is not None else [None] * S
    queue = [(a, int(i)) for a in range(S) for i in sorted(set(map(int, episodes[a])))]
    result = GroupResult(episodes=[{} for _ in range(S)])
    if not queue:
        return result
    max_steps, C = int(max_steps), int(chunk)
    block = min(max_steps, ROLLOUT_STEPS)
    own_pool = pool is None
    pool = pool or EnvPool(env_cfg)
    # what starts together: one episode, or (with a noise source, whose draws a chunk shares) all of
    # an (agent, chunk)'s episodes at once, as the per-policy path runs them
    units: list[list[tuple[int, int]]] = []
    for a, i in queue:
        if sources[a] is not None and units and units[-1][0][0] == a and units[-1][0][1] // int(chunk) == i // int(chunk):
            units[-1].append((a, i))
        else:
            units.append([(a, i)])
    P = min(len(queue), max(int(max_envs), max(map(len, units))))
    envs = pool.take(P)
    indices = list(noise.velocity_indices) if noise.velocity_indices is not None else None
    adapters, idx = [], None
    for env in envs:
        adapter, found = find_simulator(env, indices)
        adapters.append(adapter)
        idx = found
    index_np = velocity_index(adapters[0], idx)
    D = len(idx)
    space = envs[0].action_space
    discrete = not np.issubdtype(space.dtype, np.floating)
    low = high = None
    if not discrete:
        lo, hi = np.asarray(space.low), np.asarray(space.high)
        if np.all(lo == lo.flat[0]) and np.all(hi == hi.flat[0]):
            low, high = float(lo.flat[0]), float(hi.flat[0])
        else:
            low, high = torch.as_tensor(lo), torch.as_tensor(hi)
    obs_dim = int(np.prod(envs[0].observation_space.shape))
    std_t, half_width = noise_scales(std)
    policies = [_policy(a, full=src is not None) for a, src in zip(actors, sources)]
    slot_id: dict[tuple[int, int], int] = {}
    for a, i in queue:
        slot_id.setdefault((a, i // C), len(slot_id))
    mean_actions = None  # every agent's mean action per step at once, where the actors allow it
    # (obs_dim > 1: torch divides by a one-element std as by a scalar, through its reciprocal)
    if not discrete and obs_dim > 1 and all(src is None for src in sources):
        leans = [LeanPolicy.from_actor(a) for a in actors]
        parts = [lean.mean_action_parts() if lean is not None else None for lean in leans]
        if all(part is not None and part[0].device.type == "cpu" for part in parts):
            mean_actions = _MeanActions(parts, len(slot_id), C, obs_dim, int(np.prod(space.shape)), P)
    low_np, high_np = ((low, high) if low is None or isinstance(low, float) else (low.numpy(), high.numpy()))
    plain = all(type(a) is MujocoAdapter and not a.forward for a in adapters)

    # per env row: its episode (position in queue, -1: idle), observation, rewards, noise generator
    ep = np.full(P, -1, np.int64)
    obs = np.zeros((P, obs_dim), np.float32)
    nom = np.zeros((P, obs_dim), np.float32)
    rewards = np.zeros((P, max_steps), np.float32)
    length = np.zeros(P, np.int64)
    gens = [torch.Generator() for _ in range(P)]
    draw = torch.empty((P, D), dtype=torch.float32)
    draw_rows, draw_np = list(draw.unbind(0)), draw.numpy()
    act_np = np.zeros((P, *space.shape), np.float32 if not discrete else np.int64)
    # per (agent, chunk) slot: its [chunk, obs_dim] policy input (rows of closed episodes keep
    # stale values: a row's output depends on its own row only), the rows of the pool it serves
    inputs: dict[tuple[int, int], np.ndarray] = {}
    served: dict[tuple[int, int], dict[int, int]] = {}
    nom_inputs: dict[tuple[int, int], np.ndarray] = {}
    slot_rng: dict[tuple[int, int], SeedRNG] = {}
    any_source = any(x is not None for x in sources)
    position = {ai: k for k, ai in enumerate(queue)}
    free = list(range(P))
    next_unit = 0

    def fill() -> None:
        nonlocal next_unit
        free.sort()
        while next_unit < len(units) and len(units[next_unit]) <= len(free):
            for a, i in units[next_unit]:
                start(free.pop(0), a, i)
            next_unit += 1

    def start(r: int, a: int, i: int) -> None:
        ep[r] = position[(a, i)]
        s = int(seed_of(i))
        envs[r].reset(seed=s)  # the collector's set_seed (reset(seed=...)), then its first reset
        obs[r] = envs[r].reset()[0]
        nom[r] = obs[r]
        length[r] = 0
        gens[r].manual_seed(s)
        slot = (a, i // C)
        if slot not in inputs:
            inputs[slot] = np.zeros((C, obs_dim), np.float32)
            if sources[a] is not None:  # torch seeded with the chunk's first episode seed
                nom_inputs[slot] = np.zeros((C, obs_dim), np.float32)
                slot_rng[slot] = SeedRNG.from_seeds([int(seed_of((i // C) * C))])
        served.setdefault(slot, {})[r] = i % C
        if mean_actions is not None:
            mean_actions.start(r, a, slot_id[slot], i % C)

    stepper: BatchedMujocoStep | None = None
    step_obs = np.zeros((P, obs_dim), np.float32)  # the batched step's observations, all rows
    with ExitStack() as stack:
        if shift is not None:
            for env in envs:
                stack.enter_context(shift(env))
        fill()
        for r in free:  # rows left idle by whole-chunk starts: reset, so that the batched step serves all
            envs[r].reset(seed=0)
        idle_at_start = list(free)
        stepper = BatchedMujocoStep.for_envs(envs, share_models=True)  # the block's models stay as they are
        fast = False
        rew = np.zeros(P, np.float64)
        term = np.zeros(P, bool)
        trunc = np.zeros(P, bool)
        nobs = np.zeros((P, obs_dim), np.float32)
        while (ep >= 0).any():
            active = np.flatnonzero(ep >= 0)
            noise_rows: dict[int, np.ndarray] = {}
            if mean_actions is not None:
                live = []
                for slot, rows in list(served.items()):
                    if not rows:
                        del served[slot]
                        continue
                    live.append((slot[0], slot_id[slot]))
                act_np[active] = np.clip(mean_actions(obs, active, live), low_np, high_np)
            for slot, rows in (list(served.items()) if mean_actions is None else ()):
                if not rows:
                    del served[slot]
                    continue
                a = slot[0]
                x = inputs[slot]
                rr, jj = np.fromiter(rows.keys(), np.int64), np.fromiter(rows.values(), np.int64)
                x[jj] = obs[rr]
                xt = torch.from_numpy(x)
                out = policies[a](xt[0] if C == 1 else xt)
                action = out["action"]
                if discrete:
                    act_np[rr] = np.asarray(action.reshape(C).tolist())[jj]
                else:
                    sim = action if low is None else action.clamp(low, high)
                    act_np[rr] = sim.reshape(C, -1).numpy()[jj]
                if sources[a] is not None:
                    nx = nom_inputs[slot]
                    nx[jj] = nom[rr]
                    outs = {k: (v.unsqueeze(0) if C == 1 else v) for k, v in out.items() if k != "observation"}
                    step_in = {"observation": xt, "nominal_observation": torch.from_numpy(nx), **outs}
                    source = sources[a]
                    if not (isinstance(step_in, TensorDictBase) or getattr(source, "accepts_mappings", False)):
                        step_in = TensorDict(step_in, batch_size=[C])
                    with slot_rng[slot].use(0):
                        n_ = noise_from_source(source, step_in, (C, D), owner="run_group_episodes",
                                               batch="chunk").numpy()
                    for r_, j_ in zip(rr.tolist(), jj.tolist()):
                        noise_rows[r_] = n_[j_]
            nominal = ([r for r in active.tolist() if sources[queue[ep[r]][0]] is None] if any_source
                       else active.tolist())
            if distribution != "none" and nominal:
                draw_velocity_noise_rows(distribution, std_t, half_width, [draw_rows[r] for r in nominal],
                                         [gens[r] for r in nominal], draw)
            if stepper is not None and not fast:
                fast = stepper.ready()
            if fast:  # the running envs only: an idle env is reset before its next episode
                r_s, te_s, tr_s = stepper.step(act_np, step_obs, None if active.size == P else active)
                rew[active], term[active], trunc[active] = r_s[active], te_s[active], tr_s[active]
                nom[active] = step_obs[active]
                result.env_steps += active.size
            else:
                for r in active.tolist():
                    o, r_, te, tr, _ = envs[r].step(act_np[r].item() if discrete else act_np[r])
                    nom[r] = o
                    rew[r], term[r], trunc[r] = r_, te, tr
                result.env_steps += len(active)
                if stepper is not None and idle_at_start:  # their first, checked, env.step
                    for r in idle_at_start:
                        if ep[r] < 0:
                            envs[r].step(np.zeros_like(act_np[r]))
                            result.env_steps += 1
                    idle_at_start = []
            rewards[active, length[active]] = rew[active]  # float64 -> float32, as the collector stores it
            length[active] += 1
            ended = term | trunc
            finished = active[ended[active] | (length[active] >= max_steps)]
            live = active[~ended[active]]
            nobs[active] = nom[active]
            if D and live.size:
                has_source = (np.array([sources[queue[ep[r]][0]] is not None for r in live.tolist()], bool)
                              if any_source else np.zeros(live.size, bool))
                moved = live if distribution != "none" else live[has_source]  # the envs the noise moves
                if moved.size:
                    if any_source:
                        noise_moved = np.stack([noise_rows[r] if r in noise_rows else draw_np[r]
                                                for r in moved.tolist()])
                    else:
                        noise_moved = draw_np[moved]
                    if fast and plain:
                        stepper.perturb(moved, index_np, noise_moved, step_obs)
                        nobs[moved] = step_obs[moved]
                    else:
                        for k, r in enumerate(moved.tolist()):
                            nobs[r] = perturb_velocity(adapters[r], index_np, noise_moved[k])
            obs[active] = nobs[active]
            for r in finished.tolist():
                a, i = queue[ep[r]]
                n_r = int(length[r])
                result.episodes[a][i] = (_returns(rewards[r, :n_r], block), n_r)
                result.steps += n_r
                del served[(a, i // C)][r]
                ep[r] = -1
                free.append(r)
            if finished.size:
                fill()
    result.envs = len(pool.envs)
    if own_pool:
        pool.close()
    return result
