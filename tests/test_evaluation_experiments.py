"""Evaluation groups by experiment, not by label (issue 26, item 3).

- a folder of runs holding several experiments under one method's name (TG-PPO with KL budgets 0.1
  and 0.03, a fixed beta, a shorter budget) gives one group per experiment in the rows, tables and
  figures, each with a label that says what differs, and a warning naming the folders;
- one run twice (a byte-identical copy of its folder, a folder and its checkpoint file, its
  policy-only checkpoint, one folder under two spellings, a path given twice) is evaluated once,
  with a warning naming both paths;
- the progress lines name the run (its folder).

The runs are untrained CartPole checkpoints (what ``load_run`` reads) with 20-step episodes, so
each evaluation takes about a second.
"""

from __future__ import annotations

import dataclasses
import shutil

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_tg.evaluation.aggregate import aggregate
from torchrl_tg.evaluation.conditions import EvaluationConfig
from torchrl_tg.evaluation.evaluate import evaluate
from torchrl_tg.training.checkpoint import FORMAT_VERSION, policy_checkpoint, save_atomic
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import make_env, make_models

CFG = EvaluationConfig(episodes=2, noise=["gaussian"], stds=[0.01], seed=3)


def _fake_run(folder, overrides, *, frames=2048):
    """A run folder whose checkpoint holds untrained models (seeded by the run's seed) at ``frames``."""
    cfg = compose_config(["env=cartpole", "eval.max_steps=20", *overrides])
    env = make_env(cfg.env, seed=0)
    torch.manual_seed(int(cfg.seed))
    models = make_models(cfg.algo, cfg.adversary, cfg.env, env)
    env.close()
    (folder / "checkpoints").mkdir(parents=True)
    torch.save({"format_version": FORMAT_VERSION, "config": OmegaConf.to_container(cfg, resolve=True),
                "models": models.state_dict(), "frames": frames}, folder / "checkpoints" / "last.pt")
    return folder


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """Five TG-PPO experiments' worth of runs under one label, and a DR-G PPO run."""
    root = tmp_path_factory.mktemp("mixed") / "runs"
    _fake_run(root / "kl0.1_s0", ["algo=tg_ppo", "adversary.kl_target=0.1", "seed=0"])
    _fake_run(root / "kl0.1_s1", ["algo=tg_ppo", "adversary.kl_target=0.1", "seed=1"])
    _fake_run(root / "kl0.03_s0", ["algo=tg_ppo", "adversary.kl_target=0.03", "seed=0"])
    _fake_run(root / "beta_s0", ["algo=tg_ppo", "adversary.kl_target=null", "seed=0"])
    _fake_run(root / "kl0.1_short_s2", ["algo=tg_ppo", "adversary.kl_target=0.1", "seed=2"], frames=1024)
    _fake_run(root / "ppo_s0", ["seed=0"])
    return root


def test_one_group_per_experiment_with_a_label_that_says_what_differs(mixed, tmp_path):
    lines = []
    report = evaluate(mixed, CFG, out=tmp_path, log=lines.append)
    label = {r["run"].rsplit("/", 1)[-1]: r["algorithm"] for r in report["rows"]}
    assert label == {"kl0.1_s0": "tg_ppo kl=0.1 frames=2048", "kl0.1_s1": "tg_ppo kl=0.1 frames=2048",
                     "kl0.03_s0": "tg_ppo kl=0.03 frames=2048", "beta_s0": "tg_ppo beta=1.0 frames=2048",
                     "kl0.1_short_s2": "tg_ppo kl=0.1 frames=1024", "ppo_s0": "ppo-G"}
    summary = {s["algorithm"]: s["agents"] for s in aggregate(report["rows"], reps=20)["summary"]}
    assert summary == {"tg_ppo kl=0.1 frames=2048": 2, "tg_ppo kl=0.03 frames=2048": 1,
                       "tg_ppo beta=1.0 frames=2048": 1, "tg_ppo kl=0.1 frames=1024": 1, "ppo-G": 1}
    (warning,) = report["warnings"]  # one label covering four experiments: one line naming every folder
    assert warning.startswith("label 'tg_ppo' covers 4 experiments on CartPole-v1 (they differ in "
                              "adversary.kl_target, the frames trained): ")
    for name in label:
        assert (str(mixed / name) in warning) == (name != "ppo_s0")
    assert f"warning: {warning}" in lines
    # a resumed evaluation writes every row with its experiment's label, the rows already there too
    again = evaluate(mixed, dataclasses.replace(CFG, episodes=3), out=tmp_path, log=lambda _: None)
    assert {r["run"].rsplit("/", 1)[-1]: r["algorithm"] for r in again["rows"]} == label
    assert len(again["rows"]) == 6 * 3


def test_one_run_twice_is_evaluated_once_with_a_warning_naming_both(mixed, tmp_path, monkeypatch):
    root = tmp_path / "runs"
    shutil.copytree(mixed / "kl0.1_s0", root / "a")
    shutil.copytree(mixed / "kl0.1_s0", root / "a_copy")  # byte-identical
    shutil.copytree(mixed / "kl0.1_s1", root / "b")
    (root / "b_cut" / "checkpoints").mkdir(parents=True)  # b's policy-only checkpoint
    full = torch.load(root / "b" / "checkpoints" / "last.pt", weights_only=True)
    save_atomic(policy_checkpoint(full), root / "b_cut" / "checkpoints" / "last.pt")
    monkeypatch.chdir(tmp_path)
    checkpoint = root / "b" / "checkpoints" / "last.pt"
    report = evaluate([root, "runs/b", str(checkpoint), "runs/b"], CFG, out=tmp_path / "eval", log=lambda _: None)
    warnings = report["warnings"]
    assert sum(str(root / "a_copy") in w and str(root / "a") + "'" in w for w in warnings) == 1
    assert sum("runs/b" in w and str(root / "b") in w for w in warnings) >= 1  # two spellings of one folder
    assert sum(str(checkpoint) in w and str(root / "b") in w for w in warnings) == 1  # a folder and its checkpoint
    assert sum(str(root / "b_cut") in w and str(root / "b") + "'" in w for w in warnings) == 1
    assert any("'runs/b'" in w and "given" in w for w in warnings)  # the same path twice
    runs = sorted({r["run"] for r in report["rows"]})
    assert runs == [str(root / "a"), str(root / "b")]
    (s,) = aggregate(report["rows"], reps=20)["summary"]
    assert (s["agents"], s["episodes"]) == (2, 4)


def test_rows_of_a_run_found_twice_earlier_are_dropped(mixed, tmp_path):
    """An evaluation written before repeats were detected keeps no row of the repeat."""
    root = tmp_path / "runs"
    shutil.copytree(mixed / "kl0.1_s0", root / "a")
    evaluate([root / "a"], CFG, out=tmp_path / "eval", log=lambda _: None)
    path = tmp_path / "eval" / "episodes.csv"
    path.write_text(path.read_text() + "".join(line.replace(str(root / "a"), str(root / "a_copy")) + "\n"
                                               for line in path.read_text().splitlines()[1:]))
    shutil.copytree(mixed / "kl0.1_s0", root / "a_copy")
    report = evaluate(root, CFG, out=tmp_path / "eval", log=lambda _: None)
    assert {r["run"] for r in report["rows"]} == {str(root / "a")} and len(report["rows"]) == 2
    assert str(root / "a_copy") not in path.read_text()


def test_progress_lines_name_the_run(mixed, tmp_path):
    lines = []
    evaluate([mixed / "kl0.1_s0", mixed / "ppo_s0"], CFG, out=tmp_path, log=lines.append, group=False)
    progress = [line for line in lines if "episodes, mean return" in line]
    assert len(progress) == 2
    assert progress[0].startswith(f"{mixed / 'kl0.1_s0'} (tg_ppo, CartPole-v1, seed 0) gaussian_std0.01: 2 episodes")
    assert progress[1].startswith(f"{mixed / 'ppo_s0'} (ppo-G, CartPole-v1, seed 0) gaussian_std0.01: 2 episodes")


def test_summarize_labels_experiments_as_the_evaluation_does(tmp_path):
    """``torchrl-tg-summarize`` pools seeds of one experiment only, and names a label it cannot draw."""
    import json

    from torchrl_tg.evaluation.summarize import summarize_runs

    def summary_run(name, kl_target, seed, curve):
        run = tmp_path / name
        run.mkdir()
        if curve:
            (run / "logs" / name / "scalars" / "eval").mkdir(parents=True)
            (run / "logs" / name / "scalars" / "eval" / "return_mean.csv").write_text(
                "".join(f"{f},{v}\n" for f, v in curve))
        cfg = {"algo": {"name": "ppo"}, "seed": seed, "env": {"id": "Hopper-v5", "noise": {"distribution": "gaussian"}},
               "adversary": {"name": "tg", "kl_target": kl_target, "kl_per_dim": False, "beta": 1.0}}
        (run / "summary.json").write_text(json.dumps({"config": cfg, "frames": 2048,
                                                      "final_eval": {"return_mean": 10.0 + seed}}))
        return run

    runs = [summary_run("kl_s0", 0.1, 0, [(1024, 1.0), (2048, 2.0)]), summary_run("kl_s1", 0.1, 1, [(2048, 3.0)]),
            summary_run("beta_s0", None, 0, [])]
    report = summarize_runs(runs, out=tmp_path / "sum")
    assert [r["label"] for r in report["rows"]] == ["tg_ppo kl=0.1", "tg_ppo kl=0.1", "tg_ppo beta=1.0"]
    assert {k: v["seeds"] for k, v in report["summary"]["Hopper-v5"].items()} == {"tg_ppo kl=0.1": 2,
                                                                                  "tg_ppo beta=1.0": 1}
    labels, drawn = report["warnings"]
    assert labels.startswith("label 'tg_ppo' covers 2 experiments on Hopper-v5") and str(runs[2]) in labels
    assert drawn == "curves.png: Hopper-v5, 'tg_ppo beta=1.0' not drawn: none of its 1 run(s) logged eval/return_mean"
