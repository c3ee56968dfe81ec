"""The MuJoCo campaign's bookkeeping (docs/results/mujoco/campaign.py): the job locks and the tidy
per-episode CSV that ``collect`` writes from the groups' evaluations (what analyze.py reads)."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "results" / "mujoco" / "campaign.py"


@pytest.fixture()
def campaign(tmp_path, monkeypatch):
    monkeypatch.setenv("TG_CAMPAIGN_RUNS", str(tmp_path / "runs"))
    spec = importlib.util.spec_from_file_location("mujoco_campaign", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "HERE", tmp_path / "results")
    monkeypatch.setattr(module, "EPISODES_CSV", tmp_path / "results" / "episodes.csv")
    # the saved state too: no test reads or writes the repository's experiments/state
    monkeypatch.setattr(module, "STATE", tmp_path / "state" / "mujoco")
    monkeypatch.setattr(module, "FINAL", module.STATE / "FINAL.json")
    (tmp_path / "results").mkdir()
    return module


#: the columns of an evaluation's episodes.csv that collect reads
EVAL_FIELDS = ["run", "env", "frames", "commit", "condition", "noise", "std", "episode", "episode_seed", "return",
               "length"]


def _write_eval_episodes(folder: Path, rows: list[dict]) -> None:
    """An evaluation's ``episodes.csv`` in ``folder`` with ``rows``."""
    with (folder / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EVAL_FIELDS)
        w.writeheader()
        w.writerows(rows)

def test_a_live_workers_lock_holds_and_a_dead_ones_is_reclaimed(campaign):
    assert campaign._claim("hopper_v4", "ppo")
    assert not campaign._claim("hopper_v4", "ppo")  # held by this (live) process
    lock = campaign.job_dir("hopper_v4", "ppo").with_suffix(".lock")
    lock.write_text("999999999")  # no such pid
    assert campaign._claim("hopper_v4", "ppo") and lock.read_text() == str(os.getpid())
    assert campaign._claim("hopper_v4", "ppo", suffix=".eval.lock")  # evaluation locks are separate


def test_collect_writes_one_tidy_row_per_agent_condition_and_episode(campaign):
    out = campaign.eval_dir("hopper_v4", "tg_thesis")
    out.mkdir(parents=True)
    _write_eval_episodes(out, [
        {"run": f"/x/hopper_v4/tg_thesis/s{seed}", "env": "Hopper-v4", "frames": 1001472, "commit": "0123456789abcdef",
         "condition": cond, "noise": "gaussian", "std": std, "episode": ep, "episode_seed": 100 + ep,
         "return": 1000.123456 + seed + ep, "length": 1000}
        for seed in (1, 0) for cond, std in (("gaussian_std0.1", "0.1"), ("gaussian_std0.01", "0.01")) for ep in (1, 0)])
    campaign.eval_dir("hopper_v4", "ppo").mkdir(parents=True)  # not evaluated (no DONE.json): not collected
    campaign.collect()
    assert campaign.EPISODES_CSV.read_text().splitlines() == [",".join(campaign.EPISODE_FIELDS)]
    (out / "DONE.json").write_text(json.dumps({"wall_s": 1.0}))
    campaign.collect()
    with campaign.EPISODES_CSV.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and list(rows[0]) == list(campaign.EPISODE_FIELDS)
    assert {r["method"] for r in rows} == {"tg_thesis"} and {r["seed"] for r in rows} == {"0", "1"}
    assert [(r["seed"], r["condition"], r["episode"]) for r in rows[:4]] == [
        ("0", "gaussian_std0.01", "0"), ("0", "gaussian_std0.01", "1"),
        ("0", "gaussian_std0.1", "0"), ("0", "gaussian_std0.1", "1")]
    assert rows[-1]["return"] == "1002.123" and rows[0]["commit"] == "0123456789ab"


def test_training_cost_sums_the_batches_wall_time(campaign):
    log = campaign.job_dir("hopper_v4", "ppo") / "s0" / "logs" / "run" / "scalars" / "time" / "group_fps.csv"
    log.parent.mkdir(parents=True)
    per_batch = 2048 * campaign.SEEDS
    log.write_text(f"2048,{per_batch / 2}\n4096,{per_batch / 4}\n6144,{per_batch / 6}\n")  # 2 s, 4 s, 6 s
    cost = campaign.training_cost("hopper_v4", "ppo")
    assert cost == {"job": "hopper_v4/ppo", "batches": 3, "frames": 3 * per_batch, "wall_s": 12.0,
                    "group_fps": round(3 * per_batch / 12, 1), "median_batch_fps": per_batch / 4}
    assert campaign.training_cost("hopper_v4", "ppo-U") is None


def _write_one_evaluated_episode(ev: Path) -> None:
    """The evaluation's ``episodes.csv`` of hopper_v4/ppo's seed 0: one strong-noise episode (the
    attack rows read the agent's frames and commit from it)."""
    _write_eval_episodes(ev, [{"run": "/x/hopper_v4/ppo/s0", "env": "Hopper-v4", "frames": 1001472, "commit": "c" * 40,
                               "condition": "gaussian_std0.1", "noise": "gaussian", "std": 0.1, "episode": 0,
                               "episode_seed": 1, "return": 500.0, "length": 200}])


def test_collect_keeps_every_attacker_and_the_worst_attackers_episodes(campaign):
    ev, at = campaign.eval_dir("hopper_v4", "ppo"), campaign.attack_dir("hopper_v4", "ppo")
    ev.mkdir(parents=True)
    at.mkdir(parents=True)
    _write_one_evaluated_episode(ev)
    means = {("si", 0): 900.0, ("si", 1): 700.0, ("sd", 0): 800.0, ("sd", 1): 950.0}  # worst: si restart 1
    with (at / "attackers.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["run", "env", "seed", "family", "restart", "attacker_seed", "kl_radius",
                                          "std", "attack_frames", "kl_trained", "projection_scale", "kl_check",
                                          "attack_beta", "episodes", "return_mean", "return_se"])
        w.writeheader()
        for (fam, rs), m in means.items():
            w.writerow({"run": "/x/hopper_v4/ppo/s0", "env": "Hopper-v4", "seed": 0, "family": fam, "restart": rs,
                        "attacker_seed": 1, "kl_radius": 0.1, "std": 0.01, "attack_frames": 10000, "kl_trained": 0.05,
                        "projection_scale": 1.3, "kl_check": 0.1, "attack_beta": 0.001, "episodes": 2,
                        "return_mean": m, "return_se": 1.0})
    with (at / "attack_episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["run", "condition", "family", "restart", "episode", "episode_seed",
                                          "return", "length"])
        w.writeheader()
        for (fam, rs), m in means.items():
            for ep in range(2):
                w.writerow({"run": "/x/hopper_v4/ppo/s0", "condition": "strongest_kl0.1", "family": fam,
                            "restart": rs, "episode": ep, "episode_seed": 10 + ep, "return": m + ep, "length": 100})
    for folder in (ev, at):
        (folder / "DONE.json").write_text("{}")
    campaign.collect()
    with (campaign.HERE / "attackers.csv").open() as f:
        attackers = list(csv.DictReader(f))
    assert len(attackers) == 4 and [a["worst"] for a in attackers] == ["0", "1", "0", "0"]
    with campaign.EPISODES_CSV.open() as f:
        rows = [r for r in csv.DictReader(f) if r["condition"] == campaign.ATTACK_CONDITION]
    assert [(r["episode"], r["return"], r["frames"]) for r in rows] == [("0", "700.000", "1001472"),
                                                                       ("1", "701.000", "1001472")]
    assert rows[0]["commit"] == "c" * 12 and rows[0]["std"] == "0.01"



def test_a_diverged_attacker_is_kept_but_never_the_worst_case(campaign):
    """A ``diverged`` attacker (no return: strongest_attack did not evaluate it) is listed in
    attackers.csv with ``diverged = 1`` and the worst case is over the others; a file from before
    the column reads as ``diverged = 0``."""
    ev, at = campaign.eval_dir("hopper_v4", "ppo"), campaign.attack_dir("hopper_v4", "ppo")
    ev.mkdir(parents=True)
    at.mkdir(parents=True)
    _write_one_evaluated_episode(ev)
    fields = ["run", "env", "seed", "family", "restart", "kl_radius", "std", "kl_check", "episodes", "return_mean",
              "diverged"]
    with (at / "attackers.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for fam, m, bad in (("si", 900.0, 0), ("sd", "", 1)):
            w.writerow({"run": "/x/hopper_v4/ppo/s0", "env": "Hopper-v4", "seed": 0, "family": fam, "restart": 0,
                        "kl_radius": 0.1, "std": 0.01, "kl_check": 0.1 if not bad else "nan",
                        "episodes": 0 if bad else 2, "return_mean": m, "diverged": bad})
    with (at / "attack_episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["run", "condition", "family", "restart", "episode", "episode_seed",
                                          "return", "length"])
        w.writeheader()
        for ep in range(2):
            w.writerow({"run": "/x/hopper_v4/ppo/s0", "condition": "strongest_kl0.1", "family": "si", "restart": 0,
                        "episode": ep, "episode_seed": 10 + ep, "return": 900.0 + ep, "length": 100})
    for folder in (ev, at):
        (folder / "DONE.json").write_text("{}")
    campaign.collect()
    with (campaign.HERE / "attackers.csv").open() as f:
        attackers = list(csv.DictReader(f))
    assert [(a["family"], a["diverged"], a["worst"]) for a in attackers] == [("si", "0", "1"), ("sd", "1", "0")]
    with campaign.EPISODES_CSV.open() as f:
        rows = [r for r in csv.DictReader(f) if r["condition"] == campaign.ATTACK_CONDITION]
    assert [r["return"] for r in rows] == ["900.000", "901.000"]
    with (at / "attackers.csv").open("w", newline="") as f:  # a file from before the column
        w = csv.DictWriter(f, fieldnames=fields[:-1])
        w.writeheader()
        for fam, m, kl in (("si", 900.0, 0.1), ("sd", -5.0, "nan")):  # sd evaluated with NaN logits
            w.writerow({"run": "/x/hopper_v4/ppo/s0", "env": "Hopper-v4", "seed": 0, "family": fam, "restart": 0,
                        "kl_radius": 0.1, "std": 0.01, "kl_check": kl, "episodes": 2, "return_mean": m})
    campaign.collect()  # the NaN kl_check marks it, and its (lower) return is not the worst case
    with (campaign.HERE / "attackers.csv").open() as f:
        assert [(a["diverged"], a["worst"]) for a in csv.DictReader(f)] == [("0", "1"), ("1", "0")]

def test_learning_curve_is_the_mean_and_se_across_seeds_of_window_means(campaign):
    for s in range(campaign.SEEDS):
        log = campaign.job_dir("hopper_v4", "ppo") / f"s{s}" / "logs" / "run" / "scalars" / "train" / "episode_return.csv"
        log.parent.mkdir(parents=True)
        # 25 batches; seed s returns s + batch index: a window of 10 batches averages s + 4.5 (+10 per window)
        log.write_text("".join(f"{2048 * (b + 1)},{s + b}\n" for b in range(25)))
    curve = campaign.learning_curve("hopper_v4", "ppo")
    assert [c["frames"] for c in curve] == [2048 * 10, 2048 * 20]  # the last, partial window is dropped
    mean_seed = (campaign.SEEDS - 1) / 2
    sd = (sum((s - mean_seed) ** 2 for s in range(campaign.SEEDS)) / (campaign.SEEDS - 1)) ** 0.5
    assert curve[0]["return_mean"] == pytest.approx(mean_seed + 4.5) and curve[1]["return_mean"] == pytest.approx(mean_seed + 14.5)
    assert curve[0]["return_se"] == pytest.approx(sd / campaign.SEEDS ** 0.5, abs=0.01)
    assert {c["seeds"] for c in curve} == {campaign.SEEDS}


def test_the_grid_is_kept_as_one_row_per_agent_and_point(campaign):
    out = campaign.grid_dir("hopper_v4", "ppo")
    out.mkdir(parents=True)
    with (out / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["run", "env", "condition", "mass_scale", "friction_scale", "noise", "std",
                                          "return"])
        w.writeheader()
        for seed in (0, 1):
            for ret in (100.0, 110.0, 130.0):
                w.writerow({"run": f"/x/hopper_v4/ppo/s{seed}", "env": "Hopper-v4",
                            "condition": "shift_m0.8_f1.2_gaussian_std0.01", "mass_scale": 0.8, "friction_scale": 1.2,
                            "noise": "gaussian", "std": 0.01, "return": ret + seed})
    rows = campaign._agent_rows(out, "ppo")
    assert [(r["seed"], r["episodes"], r["return_mean"]) for r in rows] == [(0, 3, 113.333), (1, 3, 114.333)]
    assert rows[0]["return_sd"] == pytest.approx(15.275, abs=1e-3)  # sd of 100, 110, 130
    assert (rows[0]["mass_scale"], rows[0]["friction_scale"]) == ("0.8", "1.2")


def test_the_sweep_runs_every_evaluated_group_with_its_policies_here_final_or_not(campaign, monkeypatch):
    """PLAN.md change log 2026-12-21 10:00: the sweep's stds (HalfCheetah's five, the others' three)
    on every evaluated group whose checkpoints are on this machine, a final group included; its
    episodes are kept in ``sweep_agents.csv`` as one row per agent and std."""
    _evaluated(campaign, "tg_thesis", 100.0)
    _evaluated(campaign, "ppo", 100.0)  # evaluated, but its agents are not here
    (campaign.job_dir("hopper_v4", "tg_thesis") / "s0" / "checkpoints").mkdir(parents=True)
    campaign.FINAL.parent.mkdir(parents=True, exist_ok=True)
    campaign.FINAL.write_text(json.dumps({"hopper_v4/tg_thesis": "abc"}))
    calls = []
    monkeypatch.setattr(campaign.subprocess, "call", lambda cmd, **k: calls.append(cmd) or 0)
    campaign.run_phase("sweep", wait=False)
    assert len(calls) == 1 and str(campaign.job_dir("hopper_v4", "tg_thesis")) in calls[0]
    assert calls[0][calls[0].index("--std") + 1:] == ["0.02", "0.03", "0.05"]
    assert campaign.swept("hopper_v4", "tg_thesis") and not campaign.swept("hopper_v4", "ppo")
    cheetah = campaign.PHASES["sweep"][3]("halfcheetah_v4", "ppo")
    assert cheetah[cheetah.index("--std") + 1:] == ["0.02", "0.03", "0.05", "0.2", "0.3"]
    calls.clear()
    campaign.run_phase("evaluate", wait=False)
    assert calls == []  # the planned phases still skip a final group
    with (campaign.sweep_dir("hopper_v4", "tg_thesis") / "episodes.csv").open("w", newline="") as f:
        # the evaluation's columns: the grid's scales are there, empty off the grid
        w = csv.DictWriter(f, fieldnames=[*EVAL_FIELDS, "mass_scale", "friction_scale"])
        w.writeheader()
        w.writerows([{"run": "/x/hopper_v4/tg_thesis/s0", "env": "Hopper-v4", "frames": 10, "commit": "abc",
                      "condition": f"gaussian_std{std}", "noise": "gaussian", "std": std, "episode": ep,
                      "episode_seed": ep, "return": 10.0 * ep + (std == "0.05"), "length": 5, "mass_scale": "",
                      "friction_scale": ""} for std in ("0.02", "0.05") for ep in (0, 1, 2)])
    campaign.collect()
    with (campaign.HERE / "sweep_agents.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], r["seed"], r["std"], r["episodes"], r["return_mean"]) for r in rows] == [
        ("tg_thesis", "0", "0.02", "3", "10.0"), ("tg_thesis", "0", "0.05", "3", "11.0")]
    assert float(rows[0]["return_sd"]) == 10.0


def test_collect_keeps_each_attack_phase_apart(campaign):
    """The std-0.1 attack phase's worst attacker per agent is chosen among its own attackers and its
    episodes enter the tidy CSV under its own condition, beside the std-0.01 phase's."""
    ev = campaign.eval_dir("hopper_v4", "ppo")
    ev.mkdir(parents=True)
    _write_one_evaluated_episode(ev)
    # std 0.01: worst is sd restart 0 (600); std 0.1: worst is si restart 1 (150)
    phases = {campaign.attack_dir: (0.01, {("si", 0): 900.0, ("sd", 0): 600.0}),
              campaign.attack_strong_dir: (0.1, {("si", 1): 150.0, ("sd", 0): 200.0})}
    for folder_of, (std, means) in phases.items():
        at = folder_of("hopper_v4", "ppo")
        at.mkdir(parents=True)
        with (at / "attackers.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["run", "env", "seed", "family", "restart", "kl_radius", "std",
                                              "return_mean"])
            w.writeheader()
            for (fam, rs), m in means.items():
                w.writerow({"run": "/x/hopper_v4/ppo/s0", "env": "Hopper-v4", "seed": 0, "family": fam,
                            "restart": rs, "kl_radius": 0.1, "std": std, "return_mean": m})
        with (at / "attack_episodes.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["run", "family", "restart", "episode", "episode_seed", "return",
                                              "length"])
            w.writeheader()
            for (fam, rs), m in means.items():
                w.writerow({"run": "/x/hopper_v4/ppo/s0", "family": fam, "restart": rs, "episode": 0,
                            "episode_seed": 10, "return": m, "length": 100})
        (at / "DONE.json").write_text("{}")
    (ev / "DONE.json").write_text("{}")
    campaign.collect()
    with (campaign.HERE / "attackers.csv").open() as f:
        worst = {(a["std"], a["family"], a["restart"]) for a in csv.DictReader(f) if a["worst"] == "1"}
    assert worst == {("0.01", "sd", "0"), ("0.1", "si", "1")}
    with campaign.EPISODES_CSV.open() as f:
        by_condition = {r["condition"]: r["return"] for r in csv.DictReader(f)}
    assert by_condition[campaign.ATTACK_CONDITION] == "600.000"
    assert by_condition[campaign.ATTACK_STRONG_CONDITION] == "150.000"


def test_a_jobs_process_imports_the_package_of_the_campaigns_tree(campaign, tmp_path, monkeypatch):
    """A script run by its path from the campaign's tree (as the attack phases run
    ``strongest_attack/run.py``) imports ``torchrl_tg`` from that tree, not from the venv's editable
    install: a stand-in tree whose package says where it is."""
    import subprocess
    import sys

    tree = tmp_path / "tree"
    (tree / "torchrl_tg").mkdir(parents=True)
    (tree / "torchrl_tg" / "__init__.py").write_text("WHERE = 'the campaign tree'\n")
    script = tree / "docs" / "results" / "job.py"
    script.parent.mkdir(parents=True)
    script.write_text("import torchrl_tg\nprint(getattr(torchrl_tg, 'WHERE', torchrl_tg.__file__))\n")
    monkeypatch.setattr(campaign, "ROOT", tree)
    out = subprocess.run([sys.executable, str(script)], cwd=tree, env=campaign.child_env(),
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "the campaign tree"
    assert campaign.child_env()["OMP_NUM_THREADS"] == "1"


def _evaluated(campaign, method, ret):
    """An evaluated group (one seed, one condition, two episodes) of hopper_v4 with returns ``ret + episode``."""
    out = campaign.eval_dir("hopper_v4", method)
    out.mkdir(parents=True)
    _write_eval_episodes(out, [{"run": f"/x/hopper_v4/{method}/s0", "env": "Hopper-v4", "frames": 10, "commit": "abc",
                                "condition": "gaussian_std0.1", "noise": "gaussian", "std": "0.1", "episode": ep,
                                "episode_seed": ep, "return": ret + ep, "length": 5} for ep in (0, 1)])
    (out / "DONE.json").write_text(json.dumps({"wall_s": 1.0}))
    return out


def test_collect_keeps_the_committed_rows_of_a_group_missing_from_the_runs(campaign):
    """A group evaluated earlier whose outputs are no longer in RUNS (a new machine, or its state dropped
    once its results were committed) keeps its rows in episodes.csv; a group RUNS has replaces its own."""
    import shutil

    first = _evaluated(campaign, "tg_thesis", 100.0)
    campaign.collect()
    committed = campaign.EPISODES_CSV.read_text()
    shutil.rmtree(first)
    _evaluated(campaign, "ppo", 200.0)
    campaign.collect()
    with campaign.EPISODES_CSV.open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], r["return"]) for r in rows] == [("ppo", "200.000"), ("ppo", "201.000"),
                                                          ("tg_thesis", "100.000"), ("tg_thesis", "101.000")]
    assert all(line in campaign.EPISODES_CSV.read_text().splitlines() for line in committed.splitlines())
    shutil.rmtree(campaign.eval_dir("hopper_v4", "ppo"))
    _evaluated(campaign, "ppo", 300.0)  # evaluated again: its new rows replace its committed ones
    campaign.collect()
    with campaign.EPISODES_CSV.open() as f:
        assert [(r["method"], r["return"]) for r in csv.DictReader(f)] == [
            ("ppo", "300.000"), ("ppo", "301.000"), ("tg_thesis", "100.000"), ("tg_thesis", "101.000")]


def test_a_final_group_leaves_the_state_and_comes_back_from_its_commit(campaign, tmp_path, monkeypatch):
    """A group with every phase done leaves experiments/state at save-state once the tidy CSV holds its
    evaluation's and both attacks' rows and its saved state is committed (FINAL.json records the
    commit); before that, or with a phase missing, it is kept. restore-state brings it back from that
    commit, and the phases skip it."""
    import subprocess

    repo = tmp_path / "repo"
    repo.mkdir()
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    monkeypatch.setattr(campaign, "ROOT", repo)
    monkeypatch.setattr(campaign, "STATE", repo / "experiments" / "state" / "mujoco")
    monkeypatch.setattr(campaign, "FINAL", campaign.STATE / "FINAL.json")
    _evaluated(campaign, "tg_thesis", 100.0)
    run = campaign.job_dir("hopper_v4", "tg_thesis") / "s0"
    run.mkdir(parents=True)
    (run / "summary.json").write_text('{"a": 1}')
    monkeypatch.setattr(campaign, "complete", lambda env, method: True)
    campaign.save_state(include_running=True)  # not final yet: its policies (here its summary) saved
    saved = campaign.STATE / "hopper_v4" / "tg_thesis"
    assert (saved / "s0" / "summary.json").read_text() == '{"a": 1}'
    campaign.collect()  # the evaluation's rows
    for folder, _, _ in campaign.ATTACKS.values():
        folder("hopper_v4", "tg_thesis").mkdir(parents=True)
        (folder("hopper_v4", "tg_thesis") / "DONE.json").write_text("{}")
    campaign.grid_dir("hopper_v4", "tg_thesis").mkdir(parents=True)
    rows = {("Hopper-v4", "tg_thesis", "gaussian_std0.1")}
    rows |= {("Hopper-v4", "tg_thesis", cond) for _, _, cond in campaign.ATTACKS.values()}
    assert not campaign.final("hopper_v4", "tg_thesis", rows)  # no grid yet
    (campaign.grid_dir("hopper_v4", "tg_thesis") / "DONE.json").write_text("{}")
    assert campaign.final("hopper_v4", "tg_thesis", rows)
    assert not campaign.final("hopper_v4", "tg_thesis", rows - {("Hopper-v4", "tg_thesis", "gaussian_std0.1")})
    with campaign.EPISODES_CSV.open("a", newline="") as f:  # the attacks' rows, as collect writes them
        w = csv.DictWriter(f, fieldnames=list(campaign.EPISODE_FIELDS))
        for _, _, cond in campaign.ATTACKS.values():
            w.writerow({"env": "Hopper-v4", "method": "tg_thesis", "seed": 0, "condition": cond, "episode": 0})
    campaign.save_state(include_running=True)
    assert saved.is_dir()  # final, but its state is not committed: kept
    subprocess.run([*git, "add", "-A"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "state"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    campaign.save_state(include_running=True)
    assert not saved.exists() and json.loads(campaign.FINAL.read_text()) == {"hopper_v4/tg_thesis": head}
    calls = []
    monkeypatch.setattr(campaign.subprocess, "call", lambda *a, **k: calls.append(a) or 0)
    for name, (_, _, folder, _) in campaign.PHASES.items():  # each phase with only its own output gone
        if name in campaign.AFTER_FINAL:
            continue
        marker = folder("hopper_v4", "tg_thesis") / "DONE.json"
        marker.unlink()
        campaign.run_phase(name, wait=False)
        marker.write_text("{}")
    assert calls == []  # every phase skips the final group
    import shutil

    shutil.rmtree(campaign.job_dir("hopper_v4", "tg_thesis"))  # a new machine
    campaign.restore_state()
    assert (campaign.job_dir("hopper_v4", "tg_thesis") / "s0" / "summary.json").read_text() == '{"a": 1}'


def test_the_3m_extension_runs_after_the_18_with_its_1m_methods_overrides(campaign):
    """PLAN.md change log 2026-12-21 06:00: Hopper's DR-G and both TG-PPO variants for 3M frames,
    each its 1M method's command but for the frames (the lr annealed over 3M), queued after the 18."""
    from torchrl_tg.training.config import compose_config

    planned = [(e, m) for e in ("hopper_v4", "walker2d_v4", "halfcheetah_v4")
               for m in ("tg_thesis", "ppo-G", "ppo-U", "ppo", "tg_default", "kl_ball")]
    long = [("hopper_v4", m) for m in ("ppo-G_3M", "tg_thesis_3M", "tg_default_3M")]
    assert campaign.JOBS == planned + long
    for env, method in long:
        base = method.removesuffix("_3M")
        cmd, ref = campaign.command(env, method), campaign.command(env, base)
        assert cmd[-1] == f"hydra.run.dir={campaign.job_dir(env, method)}" != ref[-1]
        swap = {"collector.total_frames=1000000": "collector.total_frames=3000000",
                "eval.interval=1000000": "eval.interval=3000000"}
        assert cmd[:-1] == [swap.get(a, a) for a in ref[:-1]] != ref[:-1]
        cfg = compose_config(cmd[2:-1])  # the overrides as train.py composes them
        assert cfg.collector.total_frames == 3_000_000 == cfg.eval.interval
        assert cfg.num_seeds == 15 and cfg.algo.name == "ppo"
        assert campaign.frames_of(method) == 3_000_000 and campaign.frames_of(base) == 1_000_000


def test_a_final_group_saved_in_progress_is_saved_again_as_policies_not_recorded_final(campaign, tmp_path,
                                                                                      monkeypatch):
    """A group that finished and ran every phase within one session has, as its last committed
    state, the full checkpoints of its last save in progress: FINAL.json must not point there (that
    commit lacks the finished policies); save-state writes the policies first, to be committed."""
    import torch

    from torchrl_tg.training.checkpoint import FORMAT_VERSION

    def full(frames):
        return {"format_version": FORMAT_VERSION, "config": {}, "frames": frames, "iteration": 1,
                "models": {"actor": {}, "normalizer": {}, "critic": {}}, "optimizers": {}, "extra": {}}

    monkeypatch.setattr(campaign, "STATE", tmp_path / "state")
    monkeypatch.setattr(campaign, "FINAL", campaign.STATE / "FINAL.json")
    saved = campaign.STATE / "hopper_v4" / "ppo" / "s0" / "checkpoints"
    run = campaign.job_dir("hopper_v4", "ppo") / "s0" / "checkpoints"
    for folder, frames in ((saved, 600_000), (run, 1_001_472)):
        folder.mkdir(parents=True)
        torch.save(full(frames), folder / "last.pt")
    monkeypatch.setattr(campaign, "final", lambda env, method, collected: (env, method) == ("hopper_v4", "ppo"))
    monkeypatch.setattr(campaign, "complete", lambda env, method: (env, method) == ("hopper_v4", "ppo"))
    monkeypatch.setattr(campaign, "_last_commit", lambda path: "c0ffee")  # "committed as it is now"
    assert not campaign._policies_only(saved.parents[1])
    campaign.save_state(include_running=True)
    assert "hopper_v4/ppo" not in campaign._finals()
    kept = torch.load(saved / "last.pt", weights_only=True)
    assert kept["frames"] == 1_001_472 and kept["extra"]["policy_only"] and "optimizers" not in kept
    assert campaign._policies_only(saved.parents[1])
    campaign.save_state(include_running=True)  # now the committed state is the policies: final
    assert campaign._finals() == {"hopper_v4/ppo": "c0ffee"} and not saved.parents[1].exists()
