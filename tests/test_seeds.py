"""Seed-vectorised training (``num_seeds=S``) against S single runs.

The group runs its seeds' networks as stacked batched matrix products
(:mod:`torchrl_tg.modules.stacked`), which round differently from each single run's ``F.linear`` in
the last bits; the references here are the per-seed ones (each seed's own policy, noise source and
single run), compared within tolerances measured on this CPU (torch 2.13, MKL;
docs/results/seed_batching/README.md, "Equivalence"):

- the stacked policy and adversary calls against each seed's own call on the same inputs: draws
  from the seed's own generator (its generator state afterwards bitwise the single run's, integer
  actions equal), values to float32 rounding;
- each seed's first collected batch and its prepared advantages (one GAE recursion for all seeds
  where :class:`GroupAdvantage` applies) against the single run's: integer and boolean entries
  equal, float entries to float32 rounding of each tensor's scale (the simulators' states drift
  apart from the last bits of an action on);
- after one batch of updates its parameters equal the single run's to float32 rounding;
- the group writes one single-run folder per seed, resumes exactly, and refuses what it does not
  implement by field name;
- (slow) S=4 trained together vs 4 single runs: returns statistically indistinguishable.
"""

from __future__ import annotations

import importlib.util
import json

import pytest
import torch

from torchrl_tg.run_folder import RunFolder, seed_dirname
from torchrl_tg.training.build import build_group, from_config
from torchrl_tg.training.checkpoint import config_for_resume
from torchrl_tg.training.config import ConfigError, compose_config
from torchrl_tg.training.job import run
from torchrl_tg.training.seeds import GroupAdvantage, seed_config

TINY = ["collector.frames_per_batch=64", "collector.total_frames=128", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=10", "eval.interval=100000",
        "logger=none", "logger.progress_bar=false"]

#: first batch (64 frames, S = 2, the cases below): |group - single| <= BATCH_RTOL * max |single| per
#: float entry (collected and prepared). Measured: at most 7.7e-7 (CartPole logits; Hopper: 3.6e-7,
#: locs and value targets), 4.8e-7 absolute; the first 5 steps at most 4.8e-7. Tolerance 1e-5.
BATCH_RTOL = 1e-5
#: parameters after one batch of updates: |group - single| <= PARAM_RTOL * max |single| per tensor.
#: Measured: at most 3.0e-6 (TG-PPO Hopper; 3.4e-7 while collection was bitwise). Tolerance 1e-5.
PARAM_RTOL = 1e-5
#: the stacked policy / adversary call against each seed's own call on the same inputs, per float
#: output: |group - reference| <= CALL_RTOL * max |reference|. Measured (S = 4-8, 1-8 envs per seed,
#: Hopper, HalfCheetah, CartPole, 3 seeds each): at most 3.5e-7 (locs; 1.2e-7 absolute on actions),
#: normalised observations, scales, log-probabilities and the adversary's noise equal. Tolerance 1e-5.
CALL_RTOL = 1e-5


def _group_first_batch(cfg, out):
    """The group's first rollout, split, collected and prepared per seed, then one stacked update."""
    group, _, _ = build_group(cfg, out)
    parts = group.collector.split(group.collector.rollout())
    collected = [p.clone() for p in parts]
    batches = []
    for s, (t, p) in enumerate(zip(group.members, parts)):
        t._data_iter = iter([p])
        with group.updater.rng.use(s):
            batches.append(t.collect())
    rng_states = [st.clone() for st in group.collector.rng.states]  # after collection
    group.prepare(batches)
    losses = group.update(batches)
    return group, collected, batches, losses, rng_states


def _assert_td_equal(a, b, what):
    assert set(a.keys(True, True)) == set(b.keys(True, True)), what
    for k in a.keys(True, True):
        assert torch.equal(a.get(k), b.get(k)), f"{what}: {k} differs"


def _assert_close(x, ref, rtol, what):
    """Integer and boolean tensors equal; float ones within ``rtol`` of the reference's scale
    (``max |ref|``, 1 for an all-zero reference)."""
    assert x.shape == ref.shape and x.dtype == ref.dtype, what
    if not ref.is_floating_point():
        assert torch.equal(x, ref), f"{what} differs"
        return
    scale = float(ref.abs().max()) if ref.numel() else 0.0
    err = float((x - ref).abs().max()) if ref.numel() else 0.0
    assert err <= rtol * (scale or 1.0), f"{what} differs by {err:.3g} (scale {scale:.3g})"


def _assert_td_close(a, b, what, rtol=BATCH_RTOL):
    assert set(a.keys(True, True)) == set(b.keys(True, True)), what
    for k in a.keys(True, True):
        _assert_close(a.get(k), b.get(k), rtol, f"{what}: {k}")


CASES = {
    "tg_ppo-hopper": ["env=hopper", "algo=tg_ppo"],
    "ppo-cartpole-2envs": ["env=cartpole", "algo=ppo", "collector.num_envs=2"],
    "tg_ppo-hopper-adversarial": ["env=hopper", "algo=tg_ppo", "adversary.collection=adversarial"],
    "ppo-hopper-2envs": ["env=hopper", "algo=ppo", "collector.num_envs=2"],
    "ppo-hopper": ["env=hopper", "algo=ppo"],
    # DR over TG's KL ball: each env's episode kernel is per-env state, redrawn at its resets
    "ppo-hopper-2envs-kl_ball": ["env=hopper", "algo=ppo", "collector.num_envs=2",
                                 "env.noise.distribution=kl_ball"],
    # the thesis's CartPole setting: one env per seed (unbatched policy input), nominal collection
    "tg_pg-cartpole": ["env=cartpole", "algo=tg_pg", "adversary.collection=nominal"],
    "tg_ppo-cartpole-adversarial": ["env=cartpole", "algo=tg_ppo", "adversary.collection=adversarial"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_seed_equals_its_single_run(tmp_path, case):
    cfg = compose_config([*CASES[case], *TINY, "seed=3", "num_seeds=2"])
    group, collected, prepared, losses, rng_states = _group_first_batch(cfg, tmp_path / "group")
    # Gaussian and Categorical actors alike: one batched policy call per step
    assert group.collector.stacked_actor is not None
    assert group.collector.stacked_actor.discrete == (cfg.env.name == "cartpole")
    # adversarial collection: one batched adversary call per step, each seed's draws its own
    adversarial = cfg.adversary.name == "tg" and cfg.adversary.collection == "adversarial"
    assert (group.collector.stacked_adversary is not None) == adversarial
    # TorchRL's GAE (the baselines' estimator): one recursion for all seeds; TG's own per seed
    assert (group.updater.advantage is not None) == (cfg.adversary.name != "tg")
    try:
        for s, seed in enumerate((3, 4)):
            single, _ = from_config(seed_config(cfg, seed), tmp_path / f"single{seed}")
            try:
                batch = single.collect()
                # the seed's draws are its single run's, draw for draw
                assert torch.equal(torch.get_rng_state(), rng_states[s]), f"seed {seed}: generator state"
                _assert_td_close(collected[s], batch, f"seed {seed}: collected batch")
                single.prepare(batch)
                _assert_td_close(prepared[s], batch, f"seed {seed}: prepared batch")
                ref_losses = single.update(batch)
                mine = group.members[s]
                assert len(single._all_params) == len(mine._all_params)
                for p_ref, p in zip(single._all_params, mine._all_params):
                    scale = float(p_ref.detach().abs().max()) or 1.0
                    err = float((p_ref.detach() - p.detach()).abs().max())
                    assert err <= PARAM_RTOL * scale, (seed, tuple(p.shape), err, scale)
                for k in ("loss_objective", "loss_critic"):
                    assert losses[s][k] == pytest.approx(ref_losses[k], rel=1e-4, abs=1e-6), k
                if "loss_adversary" in ref_losses:
                    assert losses[s]["loss_adversary"] == pytest.approx(ref_losses["loss_adversary"],
                                                                        rel=1e-4, abs=1e-6)
            finally:
                single.close()
        # the seeds really are different runs
        assert not torch.equal(collected[0]["action"], collected[1]["action"])
    finally:
        group.close()


def _gae(gamma=0.99, seed=0, **kw):
    from tensordict.nn import TensorDictModule
    from torchrl.objectives.value import GAE

    torch.manual_seed(seed)
    net = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)),
                           ["observation"], ["state_value"])
    return GAE(gamma=gamma, lmbda=0.95, value_network=net, **kw)


def _gae_batch(shape, seed):
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(seed)
    done = torch.rand(*shape, 1, generator=g) < 0.1
    terminated = done & (torch.rand(*shape, 1, generator=g) < 0.5)
    return TensorDict({"observation": torch.randn(*shape, 3, generator=g),
                       "next": {"observation": torch.randn(*shape, 3, generator=g),
                                "reward": torch.randn(*shape, 1, generator=g), "done": done,
                                "terminated": terminated, "truncated": done & ~terminated}},
                      batch_size=shape)


@pytest.mark.parametrize("shape", [(50,), (2, 50)])
def test_group_advantage_is_each_seeds_own_gae_bitwise(shape):
    """One GAE recursion over the seeds' stacked batches against each seed's own estimator call."""
    estimators = [_gae(seed=s) for s in range(3)]
    joint = GroupAdvantage.from_estimators(estimators)
    assert joint is not None
    batches = [_gae_batch(shape, s) for s in range(3)]
    refs = [b.clone() for b in batches]
    joint(batches)
    with torch.no_grad():
        for ve, r in zip(estimators, refs):
            ve(r)
    for s, (b, r) in enumerate(zip(batches, refs)):
        _assert_td_equal(b, r, f"seed index {s}")
    assert not torch.equal(batches[0]["advantage"], batches[1]["advantage"])


def test_group_advantage_declines_what_would_mix_or_differ():
    assert GroupAdvantage.from_estimators([_gae(), _gae(gamma=0.9)]) is None  # different gamma
    assert GroupAdvantage.from_estimators([_gae(average_gae=True), _gae(average_gae=True)]) is None
    assert GroupAdvantage.from_estimators([_gae(shifted=True), _gae(shifted=True)]) is None
    assert GroupAdvantage.from_estimators([_gae(), _gae()]) is not None


def _reference_calls(members, rng, call):
    """The per-seed reference: ``call(s, member)`` for each seed under a copy of its generator state
    (the group's own states are left as they were); returns the outputs and the states after."""
    from torchrl_tg.collectors.seeds import SeedRNG

    ref_rng = SeedRNG(rng.states)
    outs = []
    for s, m in enumerate(members):
        with ref_rng.use(s), torch.no_grad():
            outs.append(call(s, m))
    return outs, ref_rng.states


@pytest.mark.parametrize("case", ["hopper-1env", "hopper-2envs", "cartpole-2envs"])
def test_stacked_actor_equals_each_seeds_own_policy(tmp_path, case):
    """One batched policy call against each seed's own policy call on the same observations (the
    per-seed reference): each seed's generator state afterwards is bitwise the reference's (its
    draws are its own, with the single run's shapes), Categorical actions are equal, and every
    float output (normalised observation, loc/scale or logits, action, log-probability, and the
    Gaussian noise ``action - loc``) agrees within ``CALL_RTOL``."""
    env, n = {"hopper-1env": ("hopper", 1), "hopper-2envs": ("hopper", 2), "cartpole-2envs": ("cartpole", 2)}[case]
    cfg = compose_config([f"env={env}", "algo=ppo", *TINY, "seed=0", "num_seeds=3", f"collector.num_envs={n}"])
    group, _, _ = build_group(cfg, tmp_path / "g")
    try:
        col, actor = group.collector, group.collector.stacked_actor
        assert actor is not None
        for norm in actor.normalizer.normalizers:  # the seeds' own normalisers, given distinct statistics
            norm.update(torch.randn(64, col.obs_dim) * (1 + torch.rand(col.obs_dim)))
        obs = torch.randn(3, n, col.obs_dim) * 2
        obs = obs[:, 0] if n == 1 else obs
        refs, ref_states = _reference_calls(col.members, col.rng, lambda s, m: m._policy_outputs(obs[s].clone()))
        with torch.no_grad():
            out = actor(obs)
        for s, ref in enumerate(refs):
            assert torch.equal(col.rng.states[s], ref_states[s]), s
            ref = {k: v for k, v in ref.items() if k != "observation"}  # the input, passed through
            assert set(ref) == set(out)
            for k, v in ref.items():
                _assert_close(out[k][s], v, CALL_RTOL, f"seed {s}: {k}")
            if not actor.discrete:
                _assert_close(out["action"][s] - out["loc"][s], ref["action"] - ref["loc"], CALL_RTOL,
                              f"seed {s}: noise")
        # a second call leaves the first call's outputs as they were (no views of reused buffers)
        kept = {k: v.clone() for k, v in out.items()}
        with torch.no_grad():
            actor(obs)
        assert all(torch.equal(out[k], kept[k]) for k in out)
    finally:
        group.close()


def test_stacked_adversary_equals_each_seeds_noise_source(tmp_path):
    """One batched noise-source call (``collection=adversarial``) against each seed's own noise
    source on its rows: generator states bitwise the reference's, noise within ``CALL_RTOL``."""
    from tensordict import TensorDict

    cfg = compose_config(["env=hopper", "algo=tg_ppo", "adversary.collection=adversarial", *TINY, "seed=0",
                          "num_seeds=3", "collector.num_envs=2"])
    group, _, _ = build_group(cfg, tmp_path / "g")
    try:
        col, adv = group.collector, group.collector.stacked_adversary
        assert adv is not None
        keys = adv._keys
        n = col.per_seed_envs
        g = torch.Generator().manual_seed(3)
        inputs = {keys.observation: torch.randn(3 * n, col.obs_dim, generator=g),
                  keys.action: torch.rand(3 * n, 3, generator=g) * 2 - 1}
        refs, ref_states = _reference_calls(col.members, col.rng, lambda s, m: m._noise_source(
            TensorDict({k: v[s * n : (s + 1) * n] for k, v in inputs.items()}, batch_size=[n])))
        with torch.no_grad():
            noise = adv(inputs)
        for s, ref in enumerate(refs):
            assert torch.equal(col.rng.states[s], ref_states[s]), s
            _assert_close(noise[s * n : (s + 1) * n], ref, CALL_RTOL, f"seed {s}: noise")
    finally:
        group.close()


def test_stacked_actor_checks_its_cached_weights_once_per_rollout(tmp_path):
    """Inside ``frozen()`` (one rollout) each cached stack is checked once, on its first use: a
    change made before entering is seen, one made inside is not (rollouts change no weight), and
    after leaving the next call sees it again."""
    cfg = compose_config(["env=hopper", "algo=ppo", *TINY, "seed=0", "num_seeds=2"])
    group, _, _ = build_group(cfg, tmp_path / "g")
    try:
        actor = group.collector.stacked_actor
        obs = torch.randn(2, 11)
        first = actor.networks[0][0].weight
        original = first.detach().clone()
        with torch.no_grad():
            before = actor(obs)["loc"]
            first.add_(1.0)  # before the rollout: must be seen
            with actor.frozen():
                changed = actor(obs)["loc"]
                first.copy_(original)  # inside: not re-checked
                stale = actor(obs)["loc"]
            fresh = actor(obs)["loc"]
        assert not torch.equal(changed, before)
        assert torch.equal(stale, changed)
        assert torch.equal(fresh, before)
        assert actor.cache._checked is None
    finally:
        group.close()


def _params(path):
    return torch.load(path / "checkpoints" / "last.pt", weights_only=True)


def test_group_run_writes_single_run_folders_and_resumes_exactly(tmp_path):
    base = ["env=hopper", "algo=tg_ppo", *TINY, "collector.total_frames=192", "seed=5", "num_seeds=2"]
    whole = run(compose_config(base), tmp_path / "whole")
    assert [r["status"] for r in whole["runs"]] == ["complete", "complete"]
    index = json.loads((tmp_path / "whole" / "seed_group.json").read_text())
    assert index["seeds"] == [5, 6] and index["frames_per_seed"] == 192
    for seed in (5, 6):
        d = tmp_path / "whole" / seed_dirname(seed)
        summary = json.loads((d / "summary.json").read_text())
        assert summary["config"]["seed"] == seed and summary["config"]["num_seeds"] == 1
        assert summary["frames"] == 192
    # stopped after one batch, then resumed from the group folder: the same parameters, bitwise
    part = run(compose_config([*base, "stop_after_frames=64"]), tmp_path / "split")
    assert part["status"] == "stopped" and [r["status"] for r in part["runs"]] == ["stopped", "stopped"]
    # what `train.py resume=<group dir> stop_after_frames=null` runs: the group's stored config
    # with this command line's overrides
    overrides = [f"resume={tmp_path / 'split'}", "stop_after_frames=null"]
    resumed = config_for_resume(compose_config(overrides), overrides)
    assert resumed.num_seeds == 2 and resumed.seed == 5 and resumed.stop_after_frames is None
    assert resumed.collector.total_frames == 192
    assert run(resumed, tmp_path / "split")["status"] == "complete"
    for seed in (5, 6):
        a = _params(tmp_path / "whole" / seed_dirname(seed))
        b = _params(tmp_path / "split" / seed_dirname(seed))
        assert a["frames"] == b["frames"] == 192
        for group in a["models"]:
            for k, v in a["models"][group].items():
                assert torch.equal(v, b["models"][group][k]), (seed, group, k)
        for player in a["optimizers"]:
            for i, st in a["optimizers"][player]["state"].items():
                for k, v in st.items():
                    assert torch.equal(v, b["optimizers"][player]["state"][i][k]), (seed, player, i, k)


def test_seed_checkpoint_resumes_as_a_single_run(tmp_path):
    """A seed folder of a stopped group is an ordinary run directory: a single run continues it."""
    base = ["env=cartpole", "algo=ppo", *TINY, "seed=1"]
    run(compose_config([*base, "num_seeds=2", "stop_after_frames=64"]), tmp_path / "g")
    seed_dir = tmp_path / "g" / seed_dirname(2)
    out = run(compose_config([*base, "seed=2", f"resume={seed_dir}"]), seed_dir)
    assert out["status"] == "complete" and out["frames"] == 128


@pytest.mark.parametrize(
    ("override", "field"),
    [("collector=single", "collector.backend"), ("algo.fused_update=false", "algo.fused_update"),
     ("adversary.alternation=strict", "adversary.alternation"), ("num_seeds=0", "num_seeds")],
)
def test_refusals_name_the_field(tmp_path, override, field):
    cfg = compose_config(["env=cartpole", "algo=tg_ppo", *TINY, "num_seeds=2", override])
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        run(cfg, tmp_path)


def test_one_entry_point_trains_a_group_into_seed_folders(tmp_path):
    """``run`` (what ``train.py`` calls) trains ``num_seeds=2`` as a group: one folder per seed with
    the single run's files, and the group's index naming them."""
    out = run(compose_config(["env=cartpole", *TINY, "num_seeds=2"]), tmp_path)
    assert out["status"] == "complete" and out["seeds"] == [0, 1]
    index = json.loads(RunFolder(tmp_path).group_index.read_text())
    assert index["dirs"] == ["s0", "s1"] and index["status"] == ["complete", "complete"]
    for seed in (0, 1):
        assert RunFolder(tmp_path).seed(seed).summary.is_file()
        assert RunFolder(tmp_path).seed(seed).checkpoint.is_file()


@pytest.mark.slow
def test_four_seeds_together_match_four_single_runs_statistically(tmp_path):
    """Training returns of S=4 in one process vs 4 single runs (CartPole PPO, 16k frames each)."""
    from scipy import stats

    base = ["env=cartpole", "algo=ppo", "collector.frames_per_batch=1024", "collector.total_frames=16384",
            "eval.interval=1000000", "eval.episodes=1", "logger=none", "logger.progress_bar=false"]
    group = run(compose_config([*base, "seed=100", "num_seeds=4"]), tmp_path / "group")
    singles = [run(compose_config([*base, f"seed={200 + i}"]), tmp_path / f"s{i}") for i in range(4)]
    a = [r["train_return_last100"] for r in group["runs"]]
    b = [r["train_return_last100"] for r in singles]
    assert all(x is not None for x in a + b)
    assert min(a) > 30 and min(b) > 30  # both learn (random CartPole: ~22)
    assert stats.mannwhitneyu(a, b).pvalue > 0.05, (a, b)


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_joblib_launcher") is None,
                    reason="hydra-joblib-launcher not installed")
def test_hydra_multirun_with_seeds_inside_each_job(tmp_path):
    """``train.py -m algo=ppo,tg_ppo num_seeds=2`` (joblib): 2 jobs, each a group of 2 seed folders."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(root / "train.py"), "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
           f"hydra.sweep.dir={tmp_path}", "env=cartpole", "algo=ppo,tg_ppo", "seed=0", "num_seeds=2", *TINY]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    summaries = sorted(tmp_path.rglob("summary.json"))
    assert len(summaries) == 4
    got = {(json.loads(p.read_text())["config"]["algo"]["name"], json.loads(p.read_text())["config"]["adversary"]["name"],
            json.loads(p.read_text())["config"]["seed"], p.parent.name) for p in summaries}
    assert got == {(a, adv, s, f"s{s}") for a, adv in (("ppo", "none"), ("ppo", "tg")) for s in (0, 1)}
    assert len(list(tmp_path.rglob("seed_group.json"))) == 2
