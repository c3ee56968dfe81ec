"""Seed-vectorised training (``num_seeds=S``) against S single runs.

- each seed's first collected batch (and its prepared advantages, one GAE recursion for all seeds
  where :class:`GroupAdvantage` applies) is bitwise the single run's;
- after one batch of updates its parameters equal the single run's to float32 rounding
  (relative 1e-5 of each tensor's scale: the batched matmuls may round differently);
- the group writes one single-run folder per seed, resumes exactly, and refuses what it does not
  implement by field name;
- (slow) S=4 trained together vs 4 single runs: returns statistically indistinguishable.
"""

from __future__ import annotations

import importlib.util
import json

import pytest
import torch

from torchrl_tg.training.checkpoint import config_for_resume
from torchrl_tg.training.config import ConfigError, compose_config
from torchrl_tg.training.seeds import (
    GroupAdvantage,
    build_group,
    run_seeds,
    seed_config,
    seed_dirname,
)
from torchrl_tg.training.trainer import from_config, run

TINY = ["collector.frames_per_batch=64", "collector.total_frames=128", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=10", "eval.interval=100000",
        "logger=none", "logger.progress_bar=false"]

#: parameters after one batch of updates: |group - single| <= PARAM_RTOL * max |single| per tensor
PARAM_RTOL = 1e-5


def _group_first_batch(cfg, out):
    """The group's first rollout, split, collected and prepared per seed, then one stacked update."""
    group, _, _ = build_group(cfg, out)
    parts = group.collector.split(group.collector.rollout())
    collected = [p.clone() for p in parts]
    batches = []
    for s, (t, p) in enumerate(zip(group.trainers, parts)):
        t._data_iter = iter([p])
        with group.rng.use(s):
            batches.append(t.collect())
    group.prepare(batches)
    losses = group.update(batches)
    return group, collected, batches, losses


def _assert_td_equal(a, b, what):
    assert set(a.keys(True, True)) == set(b.keys(True, True)), what
    for k in a.keys(True, True):
        assert torch.equal(a.get(k), b.get(k)), f"{what}: {k} differs"


CASES = {
    "tg_ppo-hopper": ["env=hopper", "algo=tg_ppo"],
    "ppo-cartpole-2envs": ["env=cartpole", "algo=ppo", "collector.num_envs=2"],
    "tg_ppo-hopper-adversarial": ["env=hopper", "algo=tg_ppo", "adversary.collection=adversarial"],
    "ppo-hopper-2envs": ["env=hopper", "algo=ppo", "collector.num_envs=2"],
    "ppo-hopper": ["env=hopper", "algo=ppo"],
    # the thesis's CartPole setting: one env per seed (unbatched policy input), nominal collection
    "tg_pg-cartpole": ["env=cartpole", "algo=tg_pg", "adversary.collection=nominal"],
    "tg_ppo-cartpole-adversarial": ["env=cartpole", "algo=tg_ppo", "adversary.collection=adversarial"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_seed_equals_its_single_run(tmp_path, case):
    cfg = compose_config([*CASES[case], *TINY, "seed=3", "num_seeds=2"])
    group, collected, prepared, losses = _group_first_batch(cfg, tmp_path / "group")
    # Gaussian and Categorical actors alike: one batched policy call per step
    assert group.collector.stacked_actor is not None
    assert group.collector.stacked_actor.discrete == (cfg.env.name == "cartpole")
    # adversarial collection: one batched adversary call per step, each seed's draws its own
    adversarial = cfg.adversary.name == "tg" and cfg.adversary.collection == "adversarial"
    assert (group.collector.stacked_adversary is not None) == adversarial
    # TorchRL's GAE (the baselines' estimator): one recursion for all seeds; TG's own per seed
    assert (group.advantage is not None) == (cfg.adversary.name != "tg")
    try:
        for s, seed in enumerate((3, 4)):
            single, _ = from_config(seed_config(cfg, seed), tmp_path / f"single{seed}")
            try:
                batch = single.collect()
                _assert_td_equal(batch, collected[s], f"seed {seed}: collected batch")
                single.prepare(batch)
                _assert_td_equal(batch, prepared[s], f"seed {seed}: prepared batch")
                ref_losses = single.update(batch)
                mine = group.trainers[s]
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


def test_stacked_actor_batches_only_layers_whose_bits_it_checked(tmp_path):
    """The batched policy's per-layer choice (one ``baddbmm`` over the seeds, per-seed products into
    aligned rows, or the per-seed reference) holds on inputs the probe did not see, and the first
    batch is the per-seed reference's."""
    cfg = compose_config(["env=hopper", "algo=ppo", *TINY, "seed=0", "num_seeds=3"])
    group, _, _ = build_group(cfg, tmp_path / "g")
    try:
        actor = group.collector.stacked_actor
        group.collector.rollout()
        assert actor.linear_paths, "the probe ran"
        assert set(actor.linear_paths.values()) <= set(actor._LINEAR_PATHS)
        g = torch.Generator().manual_seed(7)
        for (j, shape), path in actor.linear_paths.items():
            for _ in range(5):
                x = torch.randn(shape, generator=g) * 3
                ref = actor._reference_linear(j, x)
                assert torch.equal(actor._linear_by(path, j, x), ref), (j, shape, path)
                assert torch.equal(actor._linear(j, x), ref), (j, shape)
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
        first = actor.layers[0][0].weight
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
        assert actor._checked is None
    finally:
        group.close()

def _params(path):
    return torch.load(path / "checkpoints" / "last.pt", weights_only=True)


def test_group_run_writes_single_run_folders_and_resumes_exactly(tmp_path):
    base = ["env=hopper", "algo=tg_ppo", *TINY, "collector.total_frames=192", "seed=5", "num_seeds=2"]
    whole = run_seeds(compose_config(base), tmp_path / "whole")
    assert [r["status"] for r in whole["runs"]] == ["complete", "complete"]
    index = json.loads((tmp_path / "whole" / "seed_group.json").read_text())
    assert index["seeds"] == [5, 6] and index["frames_per_seed"] == 192
    for seed in (5, 6):
        d = tmp_path / "whole" / seed_dirname(seed)
        summary = json.loads((d / "summary.json").read_text())
        assert summary["config"]["seed"] == seed and summary["config"]["num_seeds"] == 1
        assert summary["frames"] == 192
    # stopped after one batch, then resumed from the group folder: the same parameters, bitwise
    part = run_seeds(compose_config([*base, "stop_after_frames=64"]), tmp_path / "split")
    assert part["status"] == "stopped" and [r["status"] for r in part["runs"]] == ["stopped", "stopped"]
    # what `train.py resume=<group dir> stop_after_frames=null` runs: the group's stored config
    # with this command line's overrides
    overrides = [f"resume={tmp_path / 'split'}", "stop_after_frames=null"]
    resumed = config_for_resume(compose_config(overrides), overrides)
    assert resumed.num_seeds == 2 and resumed.seed == 5 and resumed.stop_after_frames is None
    assert resumed.collector.total_frames == 192
    assert run_seeds(resumed, tmp_path / "split")["status"] == "complete"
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
    run_seeds(compose_config([*base, "num_seeds=2", "stop_after_frames=64"]), tmp_path / "g")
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
        run_seeds(cfg, tmp_path)


def test_single_run_entry_point_refuses_a_group(tmp_path):
    with pytest.raises(ConfigError, match="num_seeds=2.*run_seeds"):
        run(compose_config(["env=cartpole", *TINY, "num_seeds=2"]), tmp_path)


@pytest.mark.slow
def test_four_seeds_together_match_four_single_runs_statistically(tmp_path):
    """Training returns of S=4 in one process vs 4 single runs (CartPole PPO, 16k frames each)."""
    from scipy import stats

    base = ["env=cartpole", "algo=ppo", "collector.frames_per_batch=1024", "collector.total_frames=16384",
            "eval.interval=1000000", "eval.episodes=1", "logger=none", "logger.progress_bar=false"]
    group = run_seeds(compose_config([*base, "seed=100", "num_seeds=4"]), tmp_path / "group")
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
