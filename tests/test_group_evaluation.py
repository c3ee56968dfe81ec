"""Group evaluation (torchrl_tg.evaluation.group_episodes) against the per-policy path, episode by
episode: the same return and length, bit for bit, for every (agent, condition, episode seed).

The equality is by construction (module docstring: each agent's own actor on the per-policy path's
``[EPISODE_CHUNK, obs_dim]`` input, per-episode noise generators, bitwise batched env steps, the
same summation), so it is asserted exactly, with ``==`` on floats. Tiny budgets: random-init actors,
episodes of at most 40 steps, small pools (so envs are refilled and, over the last episodes, the batched
step steps only the envs still running)."""

from __future__ import annotations

import csv
import importlib.util

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_tg.evaluation.conditions import EvaluationConfig
from torchrl_tg.evaluation.evaluate import COST_COLUMNS, evaluate, run_episodes
from torchrl_tg.evaluation.experiments import experiment_key
from torchrl_tg.evaluation.group_episodes import EnvPool, run_group_episodes, supports
from torchrl_tg.evaluation.parameter_shift import ParameterShift
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import make_env, make_models

MUJOCO = importlib.util.find_spec("mujoco") is not None
needs_mujoco = pytest.mark.skipif(not MUJOCO, reason="mujoco is not installed")


def _actors(cfg, n):
    env = make_env(cfg.env, seed=0)
    out = []
    for s in range(n):
        torch.manual_seed(s)
        out.append(make_models(cfg.algo, cfg.adversary, cfg.env, env))
    env.close()
    return out


def _seed_of(i):
    return 5_000 + 13 * i


def _per_policy(env_cfg, actor, episodes, *, chunk, max_steps, shift=None, noise_source=None):
    """What evaluate_block computes: run_episodes on each chunk of ``chunk`` episode indices."""
    out = {}
    for start in sorted({i - i % chunk for i in episodes}):
        idx = list(range(start, start + chunk))
        res = run_episodes(env_cfg, actor, [_seed_of(i) for i in idx], max_steps=max_steps, shift=shift,
                           noise_source=noise_source)
        out.update({i: r for i, r in zip(idx, res) if i in episodes})
    return out


def _noise(cfg, distribution, std):
    return OmegaConf.merge(cfg.env, {"noise": {"distribution": distribution, "std": std}})


@needs_mujoco
@pytest.mark.parametrize("condition", ["gaussian", "uniform_none", "shift"])
def test_group_episodes_equal_the_per_policy_path_bitwise(condition):
    """Three Hopper agents, subsets of episodes (a resumed evaluation's), chunk 4, a pool of 5 envs
    (refills; over the last episodes the batched step steps only the running envs): every (agent, episode)
    equal."""
    cfg = compose_config(["env=hopper"])
    actors = [m.actor for m in _actors(cfg, 3)]
    episodes = [list(range(6)), [1, 4, 5], [0, 5]]
    pool = EnvPool(cfg.env)
    cases = {"gaussian": [(_noise(cfg, "gaussian", 0.1), None)],
             "uniform_none": [(_noise(cfg, "uniform", 0.05), None), (_noise(cfg, "none", 0.0), None)],
             "shift": [(_noise(cfg, "gaussian", 0.01),
                        lambda env: ParameterShift(env, mass_scale=1.5, friction_scale=0.5))]}[condition]
    for env_cfg, shift in cases:
        got = run_group_episodes(env_cfg, actors, episodes, _seed_of, max_steps=40, chunk=4, shift=shift,
                                 pool=pool, max_envs=5)
        lengths = []
        for a, actor in enumerate(actors):
            ref = _per_policy(env_cfg, actor, episodes[a], chunk=4, max_steps=40, shift=shift)
            assert got.episodes[a] == ref, (condition, a)
            lengths += [length for _, length in ref.values()]
        assert got.steps == sum(lengths)
        assert got.env_steps >= got.steps
        if condition == "gaussian":
            assert len(set(lengths)) > 1  # episodes that end at different steps (refills happen)
    pool.close()


def test_group_episodes_equal_the_per_policy_path_on_cartpole():
    """Discrete actions, no batched step (one env.step per env), one row per chunk and three."""
    cfg = compose_config(["env=cartpole", "env.noise.std=0.05"])
    actors = [m.actor for m in _actors(cfg, 2)]
    episodes = [list(range(5)), [0, 3, 4]]
    for chunk in (1, 3):
        got = run_group_episodes(cfg.env, actors, episodes, _seed_of, max_steps=40, chunk=chunk, max_envs=4)
        for a, actor in enumerate(actors):
            assert got.episodes[a] == _per_policy(cfg.env, actor, episodes[a], chunk=chunk, max_steps=40)


@needs_mujoco
def test_a_noise_source_per_agent_equals_the_per_policy_attack_path():
    """The attackers' interface: one noise source per agent (here each agent's untrained transition
    adversary), called per (agent, chunk) under that chunk's torch generator, equals run_episodes'
    ``noise_source`` path."""
    cfg = compose_config(["env=hopper", "algo=tg_ppo", "adversary=tg"])
    models = _actors(cfg, 2)
    actors = [m.actor for m in models]
    sources = [m.adversary.noise_source() for m in models]
    env_cfg = _noise(cfg, "gaussian", float(cfg.env.noise.std))  # the adversaries' nominal std
    episodes = [list(range(5)), [1, 4]]
    got = run_group_episodes(env_cfg, actors, episodes, _seed_of, max_steps=30, chunk=3,
                             noise_sources=sources, max_envs=4)
    for a in range(2):
        assert got.episodes[a] == _per_policy(env_cfg, actors[a], episodes[a], chunk=3, max_steps=30,
                                              noise_source=sources[a])


def test_supports_and_experiment_key():
    cfg = compose_config(["env=cartpole"])
    assert supports(_noise(cfg, "uniform", 0.1)) and not supports(
        OmegaConf.merge(cfg.env, {"noise": {"distribution": "kl_ball", "std": 0.1}}))
    other = OmegaConf.merge(cfg, {"seed": 4, "run_name": "x", "logger": {"group": "g"}})
    assert experiment_key(cfg) == experiment_key(other)
    assert experiment_key(cfg) != experiment_key(OmegaConf.merge(cfg, {"eval": {"max_steps": 7}}))


def _fake_run(folder, overrides):
    """A run folder holding a checkpoint of untrained models (what load_run reads)."""
    from torchrl_tg.evaluation.runs import rebuild_models

    cfg = compose_config(overrides)
    torch.manual_seed(int(cfg.seed))
    _, models = rebuild_models(OmegaConf.to_container(cfg, resolve=True),
                               _actors(cfg, 1)[0].state_dict())
    (folder / "checkpoints").mkdir(parents=True)
    torch.save({"config": OmegaConf.to_container(cfg, resolve=True), "models": models.state_dict(),
                "frames": 0}, folder / "checkpoints" / "last.pt")


@needs_mujoco
def test_evaluate_group_and_per_policy_write_the_same_csv_and_a_cost_file(tmp_path):
    """Three Hopper runs (two seeds of one experiment, one of another): the group path's
    episodes.csv equals the per-policy path's byte for byte, resumed or not; cost.csv has one row
    per block with the episode steps; the CLI's --per-policy forces the per-policy path."""
    from torchrl_tg.evaluation.cli import main

    base = ["env=hopper", "eval.max_steps=20"]
    _fake_run(tmp_path / "runs" / "a0", base + ["seed=0"])
    _fake_run(tmp_path / "runs" / "a1", base + ["seed=1"])
    _fake_run(tmp_path / "runs" / "b0", base + ["seed=0", "env.noise.distribution=uniform"])
    cfg = dict(episodes=3, noise=["gaussian"], stds=[0.1], mass_scales=[0.5], friction_scales=[1.5], seed=3)
    grouped = evaluate(tmp_path / "runs", EvaluationConfig(**cfg), out=tmp_path / "g", log=lambda _: None)
    single = evaluate(tmp_path / "runs", EvaluationConfig(**cfg), out=tmp_path / "p", log=lambda _: None,
                      group=False)
    assert (tmp_path / "g" / "episodes.csv").read_text() == (tmp_path / "p" / "episodes.csv").read_text()
    assert {(c["path"], c["runs"]) for c in grouped["cost"]} == {("group", 2), ("group", 1)}
    assert {(c["path"], c["runs"]) for c in single["cost"]} == {("per_policy", 1)}
    with (tmp_path / "g" / "cost.csv").open() as f:
        cost = list(csv.DictReader(f))
    assert tuple(cost[0]) == COST_COLUMNS and len(cost) == 4  # 2 experiments x 2 conditions
    assert sum(int(c["steps"]) for c in cost) == sum(int(r["length"]) for r in grouped["rows"])
    assert all(float(c["wall_s"]) > 0 and int(c["env_steps"]) >= int(c["steps"]) for c in cost)
    # resumed: 2 episodes, then 3 (the group path runs only the missing ones)
    evaluate(tmp_path / "runs", EvaluationConfig(**{**cfg, "episodes": 2}), out=tmp_path / "r", log=lambda _: None)
    evaluate(tmp_path / "runs", EvaluationConfig(**cfg), out=tmp_path / "r", log=lambda _: None)
    assert (tmp_path / "r" / "episodes.csv").read_text() == (tmp_path / "g" / "episodes.csv").read_text()
    assert main([str(tmp_path / "runs"), "--out", str(tmp_path / "c"), "--episodes", "3", "--noise", "gaussian",
                 "--std", "0.1", "--seed", "3", "--per-policy", "--no-figures", "--reps", "20"]) == 0
    with (tmp_path / "c" / "cost.csv").open() as f:
        assert {c["path"] for c in csv.DictReader(f)} == {"per_policy"}


@needs_mujoco
def _fitted_actors(cfg):
    """Three actors whose normalisers hold fitted, unequal statistics and clips (one clipping
    hard, one infinite), and whose MLPs differ (their seeds)."""
    import math

    from torchrl_tg.modules import ObservationNormalizer

    actors = [m.actor for m in _actors(cfg, 3)]
    g = torch.Generator().manual_seed(7)
    for actor, clip in zip(actors, (0.7, math.inf, 10.0)):
        (norm,) = [m for m in actor.modules() if isinstance(m, ObservationNormalizer)]
        with torch.no_grad():
            norm.rms.mean.copy_(torch.randn(norm.rms.mean.shape, generator=g, dtype=torch.float64))
            norm.rms.var.copy_(torch.rand(norm.rms.var.shape, generator=g, dtype=torch.float64) * 3 + 0.01)
        norm.clip = clip
    return actors


def _mean_actions_spy(monkeypatch):
    """The ``_MeanActions`` objects the group path builds, and its stacked forwards' calls."""
    from torchrl_tg.evaluation import group_episodes

    made, stacked_calls = [], []
    init, forward = group_episodes._MeanActions.__init__, group_episodes._MeanActions._stacked_forward
    monkeypatch.setattr(group_episodes._MeanActions, "__init__",
                        lambda self, *a: made.append(self) or init(self, *a))
    monkeypatch.setattr(group_episodes._MeanActions, "_stacked_forward",
                        lambda self, *a: stacked_calls.append(len(a[1])) or forward(self, *a))
    return made, stacked_calls


def _baddbmm_is_linear_here(actors, chunk):
    """Whether, on this machine, the stacked layers give ``F.linear``'s bits on these actors'
    shapes (the property the group path checks before it uses them)."""
    from torchrl_tg.collectors.policy import LeanPolicy
    from torchrl_tg.modules.stacked import run_layers, run_stacked_layers, stack_layer_plans

    plans = [LeanPolicy.from_actor(a).mean_action_parts()[4] for a in actors]
    stacked = stack_layer_plans(plans)
    x = torch.randn(len(actors), chunk, plans[0][0][1][0].shape[1], generator=torch.Generator().manual_seed(3))
    out = run_stacked_layers([(f, None, None) if f else (None, b, w.transpose(1, 2)) for f, b, w in stacked], x)
    return all(torch.equal(out[k], run_layers(plans[k], x[k])) for k in range(len(actors)))


@needs_mujoco
def test_the_stacked_mlp_is_checked_then_used_and_equals_the_per_policy_path(monkeypatch):
    """Several live (agent, chunk) slots: on the first step with a given number of them both the
    per-slot calls and the stacked forward run; where their bits agree (on this machine's BLAS)
    the stacked forward serves the following steps, and every episode equals the per-policy path."""
    cfg = compose_config(["env=hopper"])
    actors = _fitted_actors(cfg)
    made, stacked_calls = _mean_actions_spy(monkeypatch)
    env_cfg = _noise(cfg, "gaussian", 0.1)
    episodes = [list(range(6)), [0, 2, 3, 5], [1, 4]]
    got = run_group_episodes(env_cfg, actors, episodes, _seed_of, max_steps=40, chunk=2, max_envs=6)
    (mean_actions,) = made
    assert stacked_calls and max(stacked_calls) >= 3  # up to three agents' slots at once
    if _baddbmm_is_linear_here(actors, 2):
        assert mean_actions._stacked is not None and mean_actions._checked
        assert len(stacked_calls) > len(mean_actions._checked)  # used beyond its checks
    else:
        assert mean_actions._stacked is None
    for a, actor in enumerate(actors):
        assert got.episodes[a] == _per_policy(env_cfg, actor, episodes[a], chunk=2, max_steps=40), a


@needs_mujoco
def test_a_stacked_mlp_one_ulp_off_is_turned_off_and_the_episodes_stay_exact(monkeypatch):
    """A stacked forward whose outputs differ from the per-slot calls by one ulp in one entry (as
    another BLAS kernel could) is never used: the episodes still equal the per-policy path's."""
    import numpy as np

    from torchrl_tg.modules import stacked

    real = stacked.run_stacked_layers

    def one_ulp_off(plan, x):
        out = real(plan, x).clone()
        out.view(-1)[0] = torch.nextafter(out.view(-1)[0], torch.tensor(np.inf))
        return out

    monkeypatch.setattr(stacked, "run_stacked_layers", one_ulp_off)
    cfg = compose_config(["env=hopper"])
    actors = _fitted_actors(cfg)
    made, stacked_calls = _mean_actions_spy(monkeypatch)
    env_cfg = _noise(cfg, "gaussian", 0.1)
    episodes = [list(range(4)), [0, 1, 3], [2]]
    got = run_group_episodes(env_cfg, actors, episodes, _seed_of, max_steps=40, chunk=2, max_envs=6)
    assert stacked_calls == [stacked_calls[0]] and made[0]._stacked is None  # checked once, then off
    for a, actor in enumerate(actors):
        assert got.episodes[a] == _per_policy(env_cfg, actor, episodes[a], chunk=2, max_steps=40), a


def test_the_all_agents_mean_action_step_equals_the_per_policy_path_with_fitted_normalisers(monkeypatch):
    """The Gaussian actors' mean actions computed for every agent at once (the normalisation in
    numpy over all rows, each slot's MLP on its view of one buffer) are taken, and equal the
    per-policy path bit for bit when the normalisers hold fitted, unequal statistics and clips
    (one clipping hard, one infinite): untrained actors' mean 0 / var 1 would hide a difference."""
    from torchrl_tg.evaluation import group_episodes

    cfg = compose_config(["env=hopper"])
    actors = _fitted_actors(cfg)
    calls = []
    real = group_episodes._MeanActions.__call__
    monkeypatch.setattr(group_episodes._MeanActions, "__call__",
                        lambda self, *a: calls.append(1) or real(self, *a))
    env_cfg = _noise(cfg, "gaussian", 0.1)
    episodes = [list(range(5)), [0, 2, 3], [1, 4]]
    got = run_group_episodes(env_cfg, actors, episodes, _seed_of, max_steps=40, chunk=3, max_envs=4)
    assert calls
    for a, actor in enumerate(actors):
        assert got.episodes[a] == _per_policy(env_cfg, actor, episodes[a], chunk=3, max_steps=40), a


@pytest.mark.parametrize(("hidden", "chunk", "stacked"), [(20, 3, False), (20, 16, True), (64, 3, True), (64, 1, False)])
def test_the_stacked_mlp_is_only_offered_without_a_scalar_tail(hidden, chunk, stacked):
    """The stacked forward is considered only when every activation's input (``chunk x hidden``
    elements per slot) is a multiple of 64 elements, so that torch's vectorised loop never ends in
    the scalar function, and for batched (``chunk > 1``) slots."""
    from torch import nn

    from torchrl_tg.evaluation.group_episodes import _MeanActions
    from torchrl_tg.modules.stacked import layer_plan, run_layers

    nets = [nn.Sequential(nn.Linear(11, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                          nn.Linear(hidden, 3)) for _ in range(2)]
    parts = [(torch.zeros(11), torch.ones(11), 5.0, lambda h, n=n: run_layers(layer_plan(list(n)), h),
              layer_plan(list(n))) for n in nets]
    mean_actions = _MeanActions(parts, slots=2, chunk=chunk, obs_dim=11, act_dim=3, rows=4)
    assert (mean_actions._stacked is not None) == stacked
