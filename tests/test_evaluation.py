"""torchrl_tg.evaluation: parameter shifts, per-episode CSV (resumable, failures reported),
aggregation against hand-computed numbers, figures, the command line."""

from __future__ import annotations

import csv
import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchrl_tg.evaluation.aggregate import (
    aggregate,
    iqm_interval,
    markdown,
    probability_of_improvement,
)
from torchrl_tg.evaluation.cli import evaluate_and_report, main
from torchrl_tg.evaluation.conditions import EvaluationConfig, ShiftCondition, make_conditions
from torchrl_tg.evaluation.evaluate import COLUMNS, evaluate
from torchrl_tg.evaluation.figures import write_figures
from torchrl_tg.evaluation.parameter_shift import ParameterShift, model_parameters, mujoco_model
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import make_env

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "env=inverted_pendulum",
    "collector.frames_per_batch=128",
    "collector.total_frames=256",
    "algo.num_epochs=1",
    "algo.num_minibatches=4",
    "eval.episodes=1",
    "eval.max_steps=20",
    "eval.interval=128",
    "logger.progress_bar=false",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two short InvertedPendulum runs (PPO seed 0, TG-PPO seed 1), a corrupt and a crashed one."""
    from torchrl_tg.training.job import run

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    run(compose_config(TINY + ["seed=0"]), root / "0_ppo")
    run(compose_config(TINY + ["algo=tg_ppo", "seed=1"]), root / "1_tg_ppo")
    (root / "2_corrupt" / "checkpoints").mkdir(parents=True)
    (root / "2_corrupt" / "checkpoints" / "last.pt").write_bytes(b"not a checkpoint")
    (root / "3_crashed" / ".hydra").mkdir(parents=True)  # a Hydra job that died before checkpointing
    return root


SMALL = dict(episodes=2, noise=["gaussian"], stds=[0.01, 0.1], seed=7)


def _csv(path: Path) -> str:
    return path.read_text()


# ------------------------------------------------------------------------------ parameter shift
def test_parameter_shift_changes_masses_and_friction_and_restores():
    env = gym.make("Hopper-v5")
    model = mujoco_model(env)
    mass0 = model.body_mass.copy()
    fric0 = model.geom_friction.copy()
    with ParameterShift(env, mass_scale=0.5, friction_scale=1.5) as shift:
        read = model_parameters(env)  # read back from the simulator's model
        np.testing.assert_allclose(read["body_mass"], 0.5 * mass0[:])
        np.testing.assert_allclose(read["friction"], 1.5 * fric0[:, 0])
        np.testing.assert_array_equal(model.geom_friction[:, 1:], fric0[:, 1:])  # torsional/rolling kept
        np.testing.assert_allclose(shift.applied["body_mass"], read["body_mass"])
        assert mass0[1:].sum() > 0
    np.testing.assert_array_equal(model.body_mass, mass0)
    np.testing.assert_array_equal(model.geom_friction, fric0)
    with pytest.raises(RuntimeError), ParameterShift(env, mass_scale=2.0, friction_scale=2.0):
        raise RuntimeError("episode crashed")
    np.testing.assert_array_equal(model.body_mass, mass0)  # restored on an exception too
    np.testing.assert_array_equal(model.geom_friction, fric0)
    env.close()


def test_parameter_shift_reaches_the_torchrl_env_simulation():
    cfg = compose_config(TINY)
    env = make_env(cfg.env, seed=0)
    nominal = model_parameters(env)
    with ParameterShift(env, mass_scale=1.5, friction_scale=0.5):
        np.testing.assert_allclose(model_parameters(env)["body_mass"], 1.5 * nominal["body_mass"])
        np.testing.assert_allclose(model_parameters(env)["friction"], 0.5 * nominal["friction"])
    np.testing.assert_array_equal(model_parameters(env)["body_mass"], nominal["body_mass"])
    env.close()


def test_parameter_shift_damping_gravity_and_gear_through_the_same_interface():
    env = gym.make("Hopper-v5")
    model = mujoco_model(env)
    nominal = model_parameters(env)
    gear1 = model.actuator_gear[:, 1:].copy()
    with ParameterShift(env, damping_scale=2.0, gravity_scale=0.8, gear_scale=1.25) as shift:
        read = model_parameters(env)
        np.testing.assert_allclose(read["damping"], 2.0 * nominal["damping"])
        np.testing.assert_allclose(read["gravity"], 0.8 * nominal["gravity"])
        np.testing.assert_allclose(read["gear"], 1.25 * nominal["gear"])
        np.testing.assert_array_equal(read["body_mass"], nominal["body_mass"])  # scale 1: left alone
        np.testing.assert_array_equal(model.actuator_gear[:, 1:], gear1)
        assert shift.applied["gear"].sum() > 0 and nominal["damping"].sum() > 0
    for k, v in model_parameters(env).items():
        np.testing.assert_array_equal(v, nominal[k])  # all restored
    with pytest.raises(ValueError, match="gravity_scale: must be a finite number > 0"):
        ParameterShift(env, gravity_scale=-1.0)
    env.close()


def test_shift_grid_runs_every_method_under_one_noise():
    """Issue 25, item 5: the grid's noise is the condition's, the same for a run trained without
    noise (vanilla PPO) as for a DR/TG run; shift_noise='training' keeps each run's own."""
    cfg = EvaluationConfig(noise=["gaussian"], stds=[0.1], mass_scales=[1.5], friction_scales=[1],
                           gravity_scales=[1.2], gear_scales=[0.8])
    conds = [c for c in make_conditions(cfg) if isinstance(c, ShiftCondition)]
    assert [c.name for c in conds] == ["shift_m1.5_f1_gaussian_std0.01", "shift_m1_f1_g1.2_gaussian_std0.01",
                                       "shift_m1_f1_a0.8_gaussian_std0.01"]
    ppo, dr = {"distribution": "none", "std": 0.0}, {"distribution": "uniform", "std": 0.01}  # runs' own noise
    for run_noise in (ppo, dr):  # what evaluate's shift episodes run with
        assert conds[1].env_noise(run_noise) == {"distribution": "gaussian", "std": 0.01}
    env = gym.make("Hopper-v5")
    with conds[1].parameter_shift(env) as shift:
        assert (shift.mass_scale, shift.friction_scale, shift.gravity_scale, shift.gear_scale) == (1, 1, 1.2, 1)
    env.close()
    legacy = make_conditions(EvaluationConfig(noise=["gaussian"], stds=[0.1], mass_scales=[1.5],
                                              friction_scales=[1], shift_noise="training"))[1]
    assert legacy.name == "shift_m1.5_f1"
    assert legacy.env_noise(ppo) == ppo and legacy.env_noise(dr) == dr
    zero = ShiftCondition(1.0, 1.0, "gaussian", 0.0)
    assert zero.env_noise(dr) == {"distribution": "none", "std": 0.0}
    with pytest.raises(ValueError, match="shift_noise: expected"):
        EvaluationConfig(shift_noise="none")
    with pytest.raises(ValueError, match="damping_scales: every value must be finite and > 0"):
        EvaluationConfig(damping_scales=[0.0])


def test_parameter_shift_refuses_clearly():
    env = gym.make("CartPole-v1")
    with pytest.raises(ValueError, match="CartPole-v1 is not a MuJoCo env"):
        ParameterShift(env, mass_scale=1.0)
    with pytest.raises(ValueError, match="mass_scale: must be a finite number > 0"):
        ParameterShift(gym.make("Hopper-v5"), mass_scale=0.0)


# ------------------------------------------------------------------------------ config
def test_conditions_grid_and_config_errors_name_the_field():
    default = EvaluationConfig()  # the defaults: 50 episodes, both noises, std 0-0.1, final policy
    assert (default.episodes, default.noise, default.stds, default.selection) == (
        50, ["gaussian", "uniform"], [0.0, 0.01, 0.02, 0.05, 0.1], "final")
    assert [c.name for c in make_conditions(default)] == ["gaussian_std0"] + [
        f"{d}_std{s:g}" for d in ("gaussian", "uniform") for s in (0.01, 0.02, 0.05, 0.1)]
    cfg = EvaluationConfig(noise=["gaussian", "uniform"], stds=[0, 0.1], mass_scales=[0.5], friction_scales=[1, 2],
                           attack_kl=[0.01])
    assert [c.name for c in make_conditions(cfg)] == [
        "gaussian_std0", "gaussian_std0.1", "uniform_std0.1", "shift_m0.5_f1_gaussian_std0.01",
        "shift_m0.5_f2_gaussian_std0.01", "adversary_kl0.01_g1_l1_si"]
    # attackers centred on stated nominal stds: one per radius and std, named by both
    cfg = EvaluationConfig(stds=[0.1], noise=["gaussian"], attack_kl=[0.01, 0.1], attack_stds=[0.1])
    assert [c.name for c in make_conditions(cfg)][1:] == ["adversary_kl0.01_std0.1_g1_l1_si",
                                                           "adversary_kl0.1_std0.1_g1_l1_si"]
    # attacker settings other than the first attacker's are named (rows of two attackers never mix)
    cfg = EvaluationConfig(stds=[], attack_kl=[0.03], attack_gamma=0.99, attack_lmbda=0.95, attack_estimator="cell_sum",
                           attack_state_independent=False)
    assert [c.name for c in make_conditions(cfg)] == ["adversary_kl0.03_cellsum"]
    for kwargs, field in [({"stds": [-0.1]}, "stds"), ({"episodes": 0}, "episodes"),
                          ({"attack_gamma": 1.5}, "attack_gamma"), ({"attack_estimator": "exact"}, "attack_estimator"),
                          ({"attack_stds": [0.0]}, "attack_stds"),
                          ({"noise": ["laplace"]}, "noise"), ({"mass_scales": [1.0]}, "mass_scales"),
                          ({"selection": "best"}, "selection")]:
        with pytest.raises(ValueError, match=field):
            EvaluationConfig(**kwargs)
    with pytest.raises(ValueError, match="unknown field"):
        EvaluationConfig.from_dict({"episode": 3})


# ------------------------------------------------------------------------------ aggregation
def _rows(table):
    return [{"run": run, "env": "E", "algorithm": alg, "condition": "gaussian_std0.1", "kind": "noise",
             "noise": "gaussian", "std": "0.1", "return": str(ret), "selection": "final"}
            for alg, run, rets in table for ret in rets]


def test_aggregation_against_a_hand_computed_table():
    table = [("A", "a0", [1.0, 3.0]), ("A", "a1", [2.0, 2.0]), ("A", "a2", [4.0, 6.0]), ("A", "a3", [10.0, 10.0]),
             ("B", "b0", [0.0, 0.0]), ("B", "b1", [3.0, 3.0])]
    t = aggregate(_rows(table), reps=500)
    a, b = t["summary"]
    # A: agent means 2, 2, 5, 10 -> mean 4.75; sample std sqrt(((2.75^2)*2 + 0.25^2 + 5.25^2) / 3)
    assert (a["algorithm"], a["agents"], a["episodes"]) == ("A", 4, 8)
    assert a["mean"] == pytest.approx(4.75)
    assert a["se_agents"] == pytest.approx(math.sqrt((2 * 2.75**2 + 0.25**2 + 5.25**2) / 3) / 2)
    # pooled: 8 episodes 1,3,2,2,4,6,10,10: mean 4.75, squared deviations 14.0625 + 3.0625 + 2 * 7.5625
    # + 0.5625 + 1.5625 + 2 * 27.5625 = 89.5, sample variance 89.5 / 7
    assert a["pooled_mean"] == pytest.approx(4.75)
    assert a["se_pooled"] == pytest.approx(math.sqrt(89.5 / 7) / math.sqrt(8))
    # IQM of 2, 2, 5, 10: the middle half 2, 5 -> 3.5
    assert a["iqm"] == pytest.approx(3.5)
    assert a["iqm_low"] <= 3.5 <= a["iqm_high"]
    assert (b["mean"], b["se_agents"], b["iqm"]) == (pytest.approx(1.5), pytest.approx(1.5), pytest.approx(1.5))
    # the median agent (SA-PPO/ATLA): agent means 2, 2, 5, 10 -> 3.5; 95% t interval, t_{0.975, 3} = 3.18245
    assert a["median_agent"] == pytest.approx(3.5)
    half = 3.182446305284263 * a["se_agents"]
    assert (a["ci_low"], a["ci_high"]) == (pytest.approx(4.75 - half), pytest.approx(4.75 + half))
    # P(A > B): pairs (2,0) (2,3) (2,0) (2,3) (5,*) (5,*) (10,*) (10,*) -> (1+0+1+0+1+1+1+1) / 8
    pab = next(p for p in t["poi"] if p["algorithm_x"] == "A")
    assert pab["poi"] == pytest.approx(6 / 8)
    pba = next(p for p in t["poi"] if p["algorithm_x"] == "B")
    assert pba["poi"] == pytest.approx(2 / 8)
    md = markdown(t)
    assert ("| condition | algorithm | agents x episodes | mean +- SE (agents) | mean +- SE (pooled episodes) "
            "| IQM [95% CI] |") in md  # both standard errors, labelled
    assert "| gaussian_std0.1 | A | 4 x 2 | 4.8 +- 1.9 | 4.8 +- 1.3 | 3.5 [" in md
    assert "| median agent | attacker KL reached |" in md and "] | 3.5 |  |" in md  # A's median agent
    # ties count one half
    assert probability_of_improvement([1.0, 2.0], [1.0, 2.0], reps=50)[0] == pytest.approx(0.5)


def test_shift_table_mean_and_worst():
    rows = []
    for m, ret in ((0.5, 10.0), (1.0, 30.0), (1.5, 20.0)):
        rows.append({"run": "r", "env": "E", "algorithm": "A", "condition": f"shift_m{m:g}_f1", "kind": "shift",
                     "mass_scale": str(m), "friction_scale": "1", "return": str(ret)})
    (s,) = aggregate(rows, reps=50)["shift"]
    assert (s["grid_points"], s["shift_mean"], s["shift_worst"], s["worst_condition"]) == (3, 20.0, 10.0, "shift_m0.5_f1")


# ------------------------------------------------------------------------------ end to end
def test_end_to_end_two_runs_conditions_tables_and_every_figure(runs, tmp_path):
    cfg = EvaluationConfig(**SMALL, mass_scales=[0.5, 1.5], friction_scales=[1.0], attack_kl=[0.01],
                           attack_frames=200)
    lines = []
    report = evaluate(runs, cfg, out=tmp_path, log=lines.append)
    rows = report["rows"]
    assert len(report["runs"]) == 4
    # the corrupt and the crashed run: one clear line each; the other two still evaluate
    assert len(report["problems"]) == 2
    assert any("2_corrupt" in p and "truncated or corrupt" in p for p in report["problems"])
    assert any("3_crashed" in p and "no checkpoint" in p for p in report["problems"])
    assert (tmp_path / "problems.txt").read_text().count("\n") == 2
    assert len(rows) == 2 * 5 * 2  # runs x conditions x episodes
    assert {r["algorithm"] for r in rows} == {"ppo-G", "tg_ppo"}
    assert list(rows[0]) == list(COLUMNS)
    assert {r["frames"] for r in rows} == {"256"} and {r["selection"] for r in rows} == {"final"}
    adv = [r for r in rows if r["kind"] == "adversary"]
    assert adv and all(float(r["kl_reached"]) > 0 and r["kl_radius"] == "0.01" for r in adv)
    # the training std (0.01 for DR-G, the 0.01 fallback for the noiseless TG run's default) is the centre
    assert {r["std"] for r in adv} == {"0.01"}
    # every policy meets the same episode seeds in one condition
    seeds = {(r["condition"], r["episode"]): r["episode_seed"] for r in rows if r["run"].endswith("0_ppo")}
    assert all(seeds[(r["condition"], r["episode"])] == r["episode_seed"] for r in rows)
    tables = aggregate(rows, reps=100)
    assert {s["condition"] for s in tables["summary"]} == {c.name for c in make_conditions(cfg)}
    written = {p.name for p in write_figures(rows, tmp_path / "figures")}
    for stem in ("curves_InvertedPendulum-v5", "boxes_InvertedPendulum-v5", "noise_InvertedPendulum-v5",
                 "attack_InvertedPendulum-v5", "shift_InvertedPendulum-v5_ppo-G", "shift_InvertedPendulum-v5_tg_ppo"):
        for ext in ("png", "pdf"):
            assert f"{stem}.{ext}" in written
            assert (tmp_path / "figures" / f"{stem}.{ext}").stat().st_size > 1000


def test_resumed_evaluation_writes_the_same_csv(runs, tmp_path):
    full = EvaluationConfig(**SMALL)
    whole = evaluate([runs / "0_ppo", runs / "1_tg_ppo"], full, out=tmp_path / "whole", log=lambda _: None)
    # interrupted after the first condition ...
    part = EvaluationConfig(**{**SMALL, "stds": [0.01]})
    evaluate([runs / "0_ppo", runs / "1_tg_ppo"], part, out=tmp_path / "resumed", log=lambda _: None)
    # ... and inside a block (the last rows lost)
    path = tmp_path / "resumed" / "episodes.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-1]))
    logged = []
    again = evaluate([runs / "0_ppo", runs / "1_tg_ppo"], full, out=tmp_path / "resumed", log=logged.append)
    assert _csv(tmp_path / "resumed" / "episodes.csv") == _csv(tmp_path / "whole" / "episodes.csv")
    assert again["rows"] == whole["rows"]
    # the partial block (run 1, std 0.01) gets its one lost episode, the two std 0.1 blocks are new
    assert sorted(line.split(": ")[1].split(",")[0] for line in logged) == ["1 episodes", "2 episodes", "2 episodes"]
    # a finished evaluation reruns as a no-op
    logged.clear()
    evaluate([runs / "0_ppo", runs / "1_tg_ppo"], full, out=tmp_path / "resumed", log=logged.append)
    assert logged == []


def test_a_seed_group_folder_and_the_uniform_noise_grid(runs, tmp_path):
    """A ``num_seeds > 1`` group (``s0/``, ``s1/``, ``seed_group.json`` and the Hydra job's ``.hydra/``)
    is two runs, alone or inside a sweep folder, never a run that "has no checkpoint"; uniform noise
    conditions build a uniform NoisyVelocity and say so in the rows."""
    import json
    import shutil

    from torchrl_tg.envs import NoisyVelocity
    from torchrl_tg.evaluation.evaluate import _noise_env_cfg
    from torchrl_tg.evaluation.runs import discover_runs, load_run

    group = tmp_path / "sweep" / "0_ppo_inverted_pendulum_s0"
    for seed, src in ((0, "0_ppo"), (1, "1_tg_ppo")):
        shutil.copytree(runs / src, group / f"s{seed}")
    (group / "seed_group.json").write_text(json.dumps({"seeds": [0, 1], "dirs": ["s0", "s1"]}))
    (group / ".hydra").mkdir()
    assert discover_runs([group]) == discover_runs([tmp_path / "sweep"]) == [group / "s0", group / "s1"]
    cfg = EvaluationConfig(episodes=2, noise=["gaussian", "uniform"], stds=[0.1], seed=7)
    report = evaluate([group / "s0"], cfg, out=tmp_path / "eval", log=lambda _: None)
    assert report["problems"] == [] and len(report["rows"]) == 4
    assert {(r["condition"], r["noise"], r["std"]) for r in report["rows"]} == {
        ("gaussian_std0.1", "gaussian", "0.1"), ("uniform_std0.1", "uniform", "0.1")}
    run = load_run(group / "s0")
    for distribution in ("gaussian", "uniform"):
        env = make_env(_noise_env_cfg(run, distribution, 0.1))
        (noisy,) = [t for t in env.transform if isinstance(t, NoisyVelocity)]
        assert (noisy.distribution, float(noisy.std)) == (distribution, pytest.approx(0.1))
        env.close()


def test_sweep_jobs_without_a_folder_are_reported(runs, tmp_path):
    """A job of a Hydra sweep (``multirun.yaml``) that never started has no folder: one line each, named
    by its swept overrides; a crashed job's folder is reported by its own line; the rest evaluates."""
    import shutil

    from omegaconf import OmegaConf

    from torchrl_tg.evaluation.runs import expected_jobs

    sweep = tmp_path / "multirun" / "day" / "time"
    sweep.mkdir(parents=True)
    OmegaConf.save({"hydra": {"sweeper": {"_target_": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper",
                                          "params": {"seed": "0,1"}},
                              "overrides": {"task": ["algo=ppo,tg_ppo", "env=inverted_pendulum"]}}},
                   sweep / "multirun.yaml")
    assert [" ".join(j) for j in expected_jobs(sweep)] == [
        "seed=0 algo=ppo env=inverted_pendulum", "seed=0 algo=tg_ppo env=inverted_pendulum",
        "seed=1 algo=ppo env=inverted_pendulum", "seed=1 algo=tg_ppo env=inverted_pendulum"]
    shutil.copytree(runs / "0_ppo", sweep / "0_ppo_inverted_pendulum_s0")
    for num, name in ((0, "0_ppo_inverted_pendulum_s0"), (2, "2_ppo_inverted_pendulum_s1")):  # 2: crashed
        (sweep / name / ".hydra").mkdir(parents=True, exist_ok=True)
        OmegaConf.save({"hydra": {"job": {"num": num}}}, sweep / name / ".hydra" / "hydra.yaml")
    cfg = EvaluationConfig(episodes=1, noise=["gaussian"], stds=[0.1], seed=7)
    report = evaluate([tmp_path / "multirun"], cfg, out=tmp_path / "eval", log=lambda _: None)
    assert len(report["rows"]) == 1
    assert report["problems"][:2] == [
        f"sweep {str(sweep)!r}, job 1 (seed=0 algo=tg_ppo): no job folder (never started, or lost)",
        f"sweep {str(sweep)!r}, job 3 (seed=1 algo=tg_ppo): no job folder (never started, or lost)"]
    assert "2_ppo_inverted_pendulum_s1" in report["problems"][2] and "no checkpoint" in report["problems"][2]
    assert (tmp_path / "eval" / "problems.txt").read_text().count("\n") == 3


def test_a_checkpoint_file_is_evaluated_as_given(runs, tmp_path):
    ckpt = runs / "0_ppo" / "checkpoints" / "last.pt"
    rows = evaluate([ckpt], EvaluationConfig(**{**SMALL, "stds": [0.1]}), out=tmp_path, log=lambda _: None)["rows"]
    assert len(rows) == 2 and {r["selection"] for r in rows} == {"checkpoint"} and rows[0]["run"] == str(ckpt)


def test_cartpole_rule_without_kept_checkpoints_is_reported(runs, tmp_path):
    cfg = EvaluationConfig(**{**SMALL, "stds": [0.1]}, selection="cartpole_rule")
    report = evaluate([runs / "0_ppo"], cfg, out=tmp_path, log=lambda _: None)
    assert report["rows"] == [] and "keep_checkpoints" in report["problems"][0]


def test_cli_writes_tables_and_figures_and_refuses_clearly(runs, tmp_path, capsys):
    report = evaluate_and_report([runs / "0_ppo"], EvaluationConfig(**{**SMALL, "stds": [0.01, 0.1]}),
                                 out=tmp_path / "lib", reps=100)
    assert (tmp_path / "lib" / "summary.md").read_text().startswith("## InvertedPendulum-v5\n\nPolicy selection: final.")
    with (tmp_path / "lib" / "summary.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2
    assert any(p.endswith("noise_InvertedPendulum-v5.png") for p in report["figures"])
    with pytest.raises(SystemExit) as e:
        main([str(runs / "0_ppo"), "--out", str(tmp_path / "x"), "--std", "-1"])
    assert e.value.code == 2
    assert "error: stds: every value must be finite and >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "nothing_here"), "--out", str(tmp_path / "x")])
    assert "no such file or folder" in capsys.readouterr().err


def test_python_m_entry(runs, tmp_path):
    res = subprocess.run([sys.executable, "-m", "torchrl_tg.evaluation.cli", str(runs / "0_ppo"), "--out",
                          str(tmp_path), "--episodes", "1", "--noise", "gaussian", "--std", "0.1", "--reps", "50",
                          "--no-figures"], capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr
    assert "| gaussian_std0.1 | ppo-G | 1 x 1 |" in res.stdout


def test_attack_kl_target_adapts_beta():
    from torchrl_tg.evaluation.attack import AttackConfig, train_adversary
    from torchrl_tg.training.factories import make_models

    cfg = compose_config(TINY)
    proof = make_env(cfg.env, seed=0)
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof)
    proof.close()

    def make_env_fn(noise_source=None):
        return make_env(cfg.env, seed=3, noise_source=noise_source)

    _, fixed = train_adversary(models.actor, make_env_fn, AttackConfig(std=0.01, beta=0.05, frames=200,
                                                                       frames_per_batch=100, minibatch=50))
    _, adapted = train_adversary(models.actor, make_env_fn, AttackConfig(std=0.01, beta=0.05, frames=200,
                                                                         frames_per_batch=100, minibatch=50,
                                                                         kl_target=1e-6, kl_lr=0.5))
    assert fixed[-1]["beta"] == pytest.approx(0.05)
    assert adapted[-1]["beta"] > 0.05  # KL above a tiny radius: beta rises


# ------------------------------------------------------------------------------ policy selection
def test_keep_checkpoints_and_the_cartpole_rule(tmp_path):
    from torchrl_tg.evaluation.runs import load_run, select_checkpoint
    from torchrl_tg.training.job import run

    torch.set_num_threads(1)
    summary = run(compose_config(TINY + ["keep_checkpoints=true", "checkpoint_interval=128"]), tmp_path / "r")
    commit = summary["commit"]
    assert commit is None or (len(commit) == 40 and int(commit, 16) >= 0)  # git rev-parse HEAD
    kept = sorted((tmp_path / "r" / "checkpoints" / "history").glob("*.pt"))
    assert [p.name for p in kept] == ["frames_000000000128.pt", "frames_000000000256.pt"]
    payloads = [torch.load(p, weights_only=True) for p in kept]
    averages = [p["extra"]["train_return_last100"] for p in payloads]
    assert all(a is not None for a in averages)
    # the first checkpoint reaching the threshold ...
    path, _ = select_checkpoint(tmp_path / "r", "cartpole_rule", threshold=min(averages))
    assert path == kept[0]
    # ... else the best average
    path, _ = select_checkpoint(tmp_path / "r", "cartpole_rule", threshold=1e9)
    assert path == kept[max(range(2), key=lambda i: (averages[i], -i))]
    loaded = load_run(tmp_path / "r", selection="cartpole_rule", threshold=1e9)
    assert loaded.selection == "cartpole_rule" and loaded.frames == 256
    assert loaded.checkpoint_frames == int(path.name[7:-3])
    assert loaded.commit == commit
    # the final checkpoint is unchanged by keeping the history (same weights as the last kept one)
    last = torch.load(tmp_path / "r" / "checkpoints" / "last.pt", weights_only=True)["models"]
    kept_last = payloads[-1]["models"]
    assert last.keys() == kept_last.keys()
    for part in last:
        assert all(torch.equal(v, kept_last[part][k]) for k, v in last[part].items()), part


def test_pruned_history_selects_what_the_full_history_selects(tmp_path):
    """prune_history keeps the rule's pick, now and after later checkpoints (any threshold)."""
    import shutil

    from torchrl_tg.evaluation.prune import main
    from torchrl_tg.evaluation.runs import prune_history, select_checkpoint
    from torchrl_tg.training.job import run

    torch.set_num_threads(1)
    run(compose_config(TINY + ["keep_checkpoints=true", "checkpoint_interval=64", "collector.total_frames=256",
                               "collector.frames_per_batch=64"]), tmp_path / "r")
    history = sorted((tmp_path / "r" / "checkpoints" / "history").glob("*.pt"))
    averages = [torch.load(p, weights_only=True)["extra"]["train_return_last100"] for p in history]
    assert len(history) == 4
    for threshold in sorted(set(averages)) + [1e9]:
        for cut in range(1, 5):  # pruned after `cut` checkpoints, the rest added later
            d = tmp_path / f"t{threshold}_{cut}"
            shutil.copytree(tmp_path / "r", d)
            later = sorted((d / "checkpoints" / "history").glob("*.pt"))[cut:]
            stash = d / "stash"
            stash.mkdir()
            for p in later:
                shutil.move(p, stash / p.name)
            prune_history(d, threshold)
            for p in stash.iterdir():
                shutil.move(p, d / "checkpoints" / "history" / p.name)
            got, _ = select_checkpoint(d, "cartpole_rule", threshold)
            want, _ = select_checkpoint(tmp_path / "r", "cartpole_rule", threshold)
            assert got.name == want.name, (threshold, cut)
    assert main([str(tmp_path / "r"), "--threshold", "1e9"]) == 0
    assert len(list((tmp_path / "r" / "checkpoints" / "history").glob("*.pt"))) == 1


# ------------------------------------------------------------------------------ experiment configs
@pytest.mark.parametrize("name,algos,envs,frames", [
    ("thesis_cartpole_pg", "pg,tg_pg", None, 500_000),
    ("thesis_cartpole_ac", "ac,tg_ac", None, 200_000),
    ("thesis_mujoco_dr", None, "walker2d,hopper,halfcheetah,ant,reacher,inverted_pendulum", 3_000_000),
    ("thesis_mujoco_tg", None, "walker2d,hopper,halfcheetah,ant,reacher,inverted_pendulum", 3_000_000),
])
def test_experiment_configs_compose(name, algos, envs, frames):
    cfg = compose_config([f"+experiment={name}"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert cfg.collector.total_frames == frames and params.seed == "range(15)"
    assert "joblib" in cfg.hydra.launcher._target_
    if algos:
        assert cfg.env.id == "CartPole-v1" and params.algo == algos and cfg.keep_checkpoints
    else:
        assert params.env == envs and cfg.env.noise.std == 0.01
    if name == "thesis_cartpole_ac":  # the thesis's per-step AC, as near as a batch update gets
        assert (cfg.collector.frames_per_batch, cfg.optim.lr) == (64, 0.001)
    if name == "thesis_mujoco_tg":
        assert cfg.adversary.name == "tg"
    if name == "thesis_mujoco_dr":
        assert params["env.noise.distribution"] == "none,gaussian,uniform" and cfg.adversary.name == "none"


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is None,
                    reason="hydra-submitit-launcher not installed (pip install -e '.[test]')")
def test_submitit_local_two_job_sweep_then_evaluation(tmp_path):
    """``train.py -m +experiment=thesis_cartpole_pg hydra/launcher=submitit_local`` (2 jobs), then
    ``torchrl-tg-evaluate`` over the multirun folder with the thesis's CartPole selection rule."""
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "+experiment=thesis_cartpole_pg",
           "hydra/launcher=submitit_local", f"hydra.sweep.dir={tmp_path / 'mr'}", "hydra.launcher.timeout_min=10",
           "algo=pg,tg_pg", "env.noise.std=0.01", "seed=0", "collector.total_frames=256",
           "collector.frames_per_batch=128", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
           "logger.progress_bar=false", "checkpoint_interval=128"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(list((tmp_path / "mr").glob("*/summary.json"))) == 2
    report = evaluate(tmp_path / "mr", EvaluationConfig(episodes=1, noise=["gaussian"], stds=[0.01],
                                                        selection="cartpole_rule"),
                      out=tmp_path / "eval", log=lambda _: None)
    assert report["problems"] == []
    assert {(r["algorithm"], r["selection"]) for r in report["rows"]} == {("pg-G", "cartpole_rule"),
                                                                          ("tg_pg", "cartpole_rule")}


# ------------------------------------------------------------------------ batched episodes
@pytest.mark.parametrize("env_name, n", [("cartpole", 4), ("hopper", 1), ("hopper", 3)])
def test_batched_episodes_against_torchrl_rollouts_one_at_a_time(env_name, n):
    """run_episodes (one VectorCollector, one batched policy call per step) against TorchRL's
    ``env.rollout`` of each episode alone from ``make_env(seed=s)``, the loop reference: equal for
    one env and for CartPole's argmax policy; for batched Hopper, the mean action's matmul rounds
    differently per batch shape, so returns agree to float tolerance over a short horizon."""
    from torchrl.envs import ExplorationType, set_exploration_type

    from torchrl_tg.evaluation.evaluate import run_episodes
    from torchrl_tg.training.factories import make_models

    cfg = compose_config([f"env={env_name}", "env.noise.std=0.05"])
    env = make_env(cfg.env, seed=0)
    torch.manual_seed(0)
    actor = make_models(cfg.algo, cfg.adversary, cfg.env, env).actor
    env.close()
    seeds = [11, 12, 13, 14][:n]
    max_steps = 200 if env_name == "cartpole" else 40
    batched = run_episodes(cfg.env, actor, seeds, max_steps=max_steps)
    for s, (ret, length) in zip(seeds, batched):
        env = make_env(cfg.env, seed=s)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(max_steps, actor, break_when_any_done=True)
        env.close()
        assert length == td.shape[-1], (s, length, td.shape)
        ref = float(td["next", "reward"].double().sum())
        if env_name == "cartpole" or n == 1:
            assert ret == pytest.approx(ref, rel=1e-12), s
        else:
            assert ret == pytest.approx(ref, rel=1e-4), s


def test_attacker_settings_reach_the_attack_trainer(runs, tmp_path, monkeypatch):
    """The CLI's attacker flags become the AttackConfig the attacker is trained with."""
    import torchrl_tg.evaluation.attack as attack
    from torchrl_tg.evaluation.cli import main

    seen = []
    real = attack.train_adversary

    def spy(policy, make_env_fn, cfg, **kwargs):
        seen.append(cfg)
        return real(policy, make_env_fn, cfg, **kwargs)

    monkeypatch.setattr(attack, "train_adversary", spy)
    assert main([str(runs / "0_ppo"), "--out", str(tmp_path), "--episodes", "1", "--noise", "gaussian", "--std",
                 "--attack-kl", "0.01", "--attack-frames", "200", "--attack-gamma", "0.99", "--attack-lmbda", "0.9",
                 "--no-attack-state-independent", "--no-figures", "--reps", "10"]) == 0
    assert [(c.gamma, c.lmbda, c.estimator, c.state_independent, c.kl_target) for c in seen] == [
        (0.99, 0.9, "score", False, 0.01)]


def test_attacker_centred_on_a_stated_std(runs, tmp_path):
    """``attack_stds``: the attacker's nominal kernel (and so its noise) has the stated std."""
    cfg = EvaluationConfig(episodes=1, noise=["gaussian"], stds=[], attack_kl=[0.01], attack_stds=[0.05],
                           attack_frames=200, seed=7)
    rows = evaluate(runs / "0_ppo", cfg, out=tmp_path, log=lambda _: None)["rows"]
    assert [(r["condition"], r["std"], r["noise"]) for r in rows] == [("adversary_kl0.01_std0.05_g1_l1_si", "0.05", "adversary")]


def test_bootstrap_intervals_are_reproducible_and_leave_numpy_alone():
    # rliable resamples with numpy's global generator; the seed must fix the interval anyway
    scores = [1.0, 4.0, 2.0, 8.0, 5.0, 7.0, 3.0, 9.0]
    first = iqm_interval(scores, reps=200, seed=3)
    np.random.rand()  # a caller's draws between aggregations
    assert iqm_interval(scores, reps=200, seed=3) == first
    assert iqm_interval(scores, reps=200, seed=4) != first
    p = probability_of_improvement(scores, scores[:5], reps=200, seed=3)
    np.random.rand()
    assert probability_of_improvement(scores, scores[:5], reps=200, seed=3) == p
    # the caller's stream goes on where it was, as if no bootstrap had run
    np.random.seed(1)
    expected = np.random.rand(2)
    np.random.seed(1)
    a = np.random.rand()
    iqm_interval(scores, reps=50, seed=3)
    assert [a, np.random.rand()] == list(expected)


def test_box_panels_are_the_stds_that_were_evaluated(tmp_path, monkeypatch):
    from torchrl_tg.evaluation import figures

    titles = []
    real = figures._save

    def save(fig, out, stem):
        titles.extend(ax.get_title() for ax in fig.axes)
        return real(fig, out, stem)

    monkeypatch.setattr(figures, "_save", save)

    def rows(stds):
        return [{"env": "E", "kind": "noise", "noise": "gaussian", "std": str(s), "algorithm": a,
                 "return": str(r)} for s in stds for a in ("A", "B") for r in (1.0, 2.0, 3.0)]

    figures.boxes_figure(rows([0.01, 0.1]), tmp_path, 0.01, 0.1)
    assert titles == ["weak Gaussian noise\nstd 0.01", "strong Gaussian noise\nstd 0.1"]
    titles.clear()  # CartPole's grid ends at 0.02: no empty strong panel, the largest std stands in
    figures.boxes_figure(rows([0, 0.01, 0.015, 0.02]), tmp_path, 0.01, 0.1)
    assert titles == ["weak Gaussian noise\nstd 0.01", "strongest evaluated Gaussian noise\nstd 0.02"]
    titles.clear()
    assert figures.boxes_figure(rows([0.05]), tmp_path, 0.01, 0.1)  # no weak std: one panel
    assert titles == ["strongest evaluated Gaussian noise\nstd 0.05"]


def test_a_policy_only_checkpoint_evaluates_as_the_full_one_and_refuses_to_resume(runs, tmp_path):
    """``policy_checkpoint`` (a finished campaign group's committed state) keeps what evaluation
    reads: the same episodes as the full checkpoint, in a smaller file; resuming from it is refused."""
    import shutil

    from torchrl_tg.training.checkpoint import (
        CheckpointError,
        load_checkpoint,
        policy_checkpoint,
        save_atomic,
    )

    full = runs / "1_tg_ppo"
    cut = tmp_path / "cut"
    shutil.copytree(full, cut)
    payload = torch.load(full / "checkpoints" / "last.pt", weights_only=True, map_location="cpu")
    save_atomic(policy_checkpoint(payload), cut / "checkpoints" / "last.pt")
    assert (cut / "checkpoints" / "last.pt").stat().st_size < 0.6 * (full / "checkpoints" / "last.pt").stat().st_size
    cfg = EvaluationConfig(**{**SMALL, "stds": [0.1]})
    a = evaluate([full], cfg, out=tmp_path / "a", log=lambda _: None)["rows"]
    b = evaluate([cut], cfg, out=tmp_path / "b", log=lambda _: None)["rows"]
    key = ("episode", "return", "length")
    assert [tuple(r[k] for k in key) for r in a] == [tuple(r[k] for k in key) for r in b] and len(a) == 2
    with pytest.raises(CheckpointError, match="holds only the policy"):
        load_checkpoint(cut, config=payload["config"])


def test_rebuilt_models_of_one_architecture_are_independent_copies_holding_their_own_state():
    """rebuild_models builds an architecture's networks once and copies them per run: every run's
    networks hold exactly its own state, and no run's networks are another's."""
    from omegaconf import OmegaConf

    from torchrl_tg.evaluation import runs as runs_module
    from torchrl_tg.training.factories import make_env, make_models

    cfg = compose_config(TINY)
    plain = OmegaConf.to_container(cfg, resolve=True)
    states = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        env = make_env(cfg.env, seed=0)
        states.append(make_models(cfg.algo, cfg.adversary, cfg.env, env).state_dict())
        env.close()
    assert not all(torch.equal(states[0]["actor"][k], states[1]["actor"][k]) for k in states[0]["actor"])
    runs_module._TEMPLATES.clear()
    (_, a), (_, b) = (runs_module.rebuild_models({**plain, "seed": s}, states[s]) for s in (0, 1))
    assert len(runs_module._TEMPLATES) == 1 and a.actor is not b.actor
    for models, state in ((a, states[0]), (b, states[1])):
        for name, value in models.actor.state_dict().items():
            assert torch.equal(value, state["actor"][name]), name
    with torch.no_grad():
        next(b.actor.parameters()).add_(1.0)
    assert all(torch.equal(v, states[0]["actor"][k]) for k, v in a.actor.state_dict().items())
