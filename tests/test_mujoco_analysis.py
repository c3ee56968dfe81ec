"""The MuJoCo experiment's analysis script (docs/results/mujoco/analyze.py) on synthetic episodes.

Its statistics are the package's (``evaluation.aggregate``); what is new there is tested here:
Holm's correction against a hand-computed case, the method read from a run's folder, the verdicts
per pre-registered claim and per thesis cell, on an ``episodes.csv`` whose answer is known.
"""

from __future__ import annotations

import csv
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("scipy")
pytest.importorskip("rliable")

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "results" / "mujoco" / "analyze.py"


@pytest.fixture(scope="module")
def analyze():
    spec = importlib.util.spec_from_file_location("mujoco_analyze", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_holm_against_a_hand_computed_case(analyze):
    # sorted p: 0.01 (x4 = 0.04), 0.02 (x3 = 0.06), 0.03 (x2 = 0.06, kept monotone), 0.5 (x1 = 0.5)
    assert analyze.holm([0.03, 0.5, 0.01, 0.02]) == pytest.approx([0.06, 0.5, 0.04, 0.06])
    assert analyze.holm([0.9, 0.9]) == [1.0, 1.0]


def test_method_is_the_run_folders_parent(analyze):
    assert analyze.method_of("/work/runs/mujoco/hopper_v4/tg_thesis/s3") == "tg_thesis"
    assert analyze.method_of("runs/hopper_v4/ppo-G/s12") == "ppo-G"


def _write(path: Path, returns: dict[tuple[str, str], float]) -> None:
    """15 agents x 4 episodes per (method, condition) on Hopper-v4; agent i returns base + i."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "env", "condition", "return"])
        for (method, cond), base in returns.items():
            for seed in range(15):
                for ep in range(4):
                    w.writerow([f"runs/hopper_v4/{method}/s{seed}", "Hopper-v4", cond, base + seed + 0.1 * ep])


def test_verdicts_on_known_answers(analyze, tmp_path):
    weak, strong = "gaussian_std0.01", "gaussian_std0.1"
    returns = {}
    for method, (w, s) in {"tg_thesis": (1698, 2000), "ppo": (1000, 1000), "ppo-G": (1700, 1000),
                           "ppo-U": (5000, 1000), "tg_default": (1500, 1500), "kl_ball": (1500, 1499)}.items():
        returns[(method, weak)], returns[(method, strong)] = w, s
    _write(tmp_path / "episodes.csv", returns)
    out = analyze.analyze(tmp_path / "episodes.csv", {"weak": weak, "strong": strong, "attack": ""}, reps=200)
    by = {(t["claim"], t["condition"], t["x"], t["y"]): t for t in out["tests"]}
    # strong: TG-PPO (thesis) 2000 + i vs 1000 + i: resolved for all three baselines
    assert all(by[("C1", strong, "tg_thesis", b)]["verdict"] == "agrees" for b in ("ppo", "ppo-G", "ppo-U"))
    assert by[("C1", strong, "tg_thesis", "ppo")]["poi"] == pytest.approx(1.0)
    # weak: better than PPO, overlapping with DR-G (1698 vs 1700 + i: unresolved), far below DR-U
    assert by[("C2", weak, "tg_thesis", "ppo")]["verdict"] == "agrees"
    assert by[("C2", weak, "tg_thesis", "ppo-G")]["verdict"] == "unresolved"
    assert by[("C2", weak, "tg_thesis", "ppo-U")]["verdict"] == "disagrees"
    # the control differs by 1 out of a spread of 15: unresolved
    assert by[("C4", strong, "tg_default", "kl_ball")]["verdict"] == "unresolved"
    # C1 measured 3 of its 9 planned comparisons (one env has data): Holm runs over all 9, the 6
    # missing ones at p = 1, so the smallest p is multiplied by 9, not 3
    c1 = [t for t in out["tests"] if t["claim"] == "C1"]
    assert len(c1) == 3 and {(t["family_size"], t["family_measured"]) for t in c1} == {(9, 3)}
    first = min(c1, key=lambda t: t["p_greater"])
    assert first["p_greater_holm"] == pytest.approx(min(1.0, 9 * first["p_greater"]))
    # thesis cells: Hopper TG-PPO weak (1698) vs ours 1698 + 7.15 mean, CI ~ +-4.4: below ours
    cell = next(r for r in out["thesis"] if r["table"] == "5.2" and r["env"] == "Hopper" and r["method"] == "tg_thesis")
    assert cell["ours_mean"] == pytest.approx(1698 + 7 + 0.15)
    assert cell["verdict"] == "ours higher"
    missing = next(r for r in out["thesis"] if r["env"] == "Walker2d")
    assert "verdict" not in missing  # no Walker2d data: no verdict


def test_summary_rows_are_the_cells_in_the_readmes_form(analyze, tmp_path):
    weak, strong = "gaussian_std0.01", "gaussian_std0.1"
    _write(tmp_path / "episodes.csv", {("ppo", weak): 1000, ("ppo", strong): 500, ("tg_thesis", strong): 2000,
                                       ("tg_thesis", "strongest_kl0.1_std0.01"): 1500})
    out = analyze.analyze(tmp_path / "episodes.csv", {"weak": weak, "strong": strong, "attack": ""}, reps=50)
    rows = out["summary"]
    # PLAN.md's order (the thesis's TG-PPO first), weak and strong before the attack; agent i's mean
    # is base + i + 0.15, so the mean and the median agent are base + 7.15 and the SE sqrt(20 / 15)
    assert [r["method"] for r in rows] == ["tg_thesis", "ppo"]
    assert list(rows[0]) == ["env", "method", weak, strong, "strongest_kl0.1_std0.01"]
    assert rows[0] == {"env": "Hopper-v4", "method": "tg_thesis", weak: "", strong: "2007 +- 1 (2007)",
                       "strongest_kl0.1_std0.01": "1507 +- 1 (1507)"}
    assert rows[1][weak] == "1007 +- 1 (1007)" and rows[1]["strongest_kl0.1_std0.01"] == ""
    few = [{"env": "Hopper-v4", "method": "ppo", "condition": weak, "agents": 5, "mean": 10.4,
            "se_agents": 2.6, "median_agent": 9.5}]
    assert analyze.summary(few, {"weak": weak, "strong": strong})[0][weak] == "10 +- 3 (10) [5 agents]"


def test_a_claim_agrees_only_when_every_planned_comparison_agrees(analyze):
    planned = [("C1", env, "strong", "tg_thesis", b) for env in ("Hopper-v4", "Walker2d-v4") for b in ("ppo", "ppo-G")]
    planned.append(("C4", "Hopper-v4", "strong", "tg_default", "kl_ball"))

    def t(claim, env, y, verdict):
        return {"claim": claim, "env": env, "y": y, "verdict": verdict}

    tests = [t("C1", "Hopper-v4", "ppo", "agrees"), t("C1", "Hopper-v4", "ppo-G", "agrees"),
             t("C1", "Walker2d-v4", "ppo", "agrees")]  # Walker2d's ppo-G comparison not measured yet
    by = {(r["claim"], r["scope"]): r for r in analyze.claims(tests, planned)}
    assert [k for k in by] == [("C1", "all"), ("C1", "Hopper-v4"), ("C1", "Walker2d-v4"), ("C4", "all"),
                               ("C4", "Hopper-v4")]
    assert by[("C1", "Hopper-v4")]["verdict"] == "agrees"
    assert (by[("C1", "all")]["planned"], by[("C1", "all")]["measured"], by[("C1", "all")]["agrees"]) == (4, 3, 3)
    # three of four agree and the fourth is missing: not yet the claim
    assert by[("C1", "all")]["verdict"] == "unresolved" and by[("C1", "Walker2d-v4")]["verdict"] == "unresolved"
    assert by[("C4", "all")] == {"claim": "C4", "scope": "all", "planned": 1, "measured": 0, "agrees": 0,
                                 "disagrees": 0, "unresolved": 0, "verdict": "unresolved"}
    # one comparison resolved the other way decides the claim, whatever the rest
    tests.append(t("C1", "Walker2d-v4", "ppo-G", "disagrees"))
    by = {(r["claim"], r["scope"]): r for r in analyze.claims(tests, planned)}
    assert by[("C1", "all")]["verdict"] == "disagrees" and by[("C1", "Hopper-v4")]["verdict"] == "agrees"
    tests[-1] = t("C1", "Walker2d-v4", "ppo-G", "agrees")
    by = {(r["claim"], r["scope"]): r for r in analyze.claims(tests, planned)}
    assert by[("C1", "all")]["verdict"] == "agrees" and by[("C1", "all")]["unresolved"] == 0


def test_the_3m_extension_is_its_own_family_and_its_own_thesis_rows(analyze, tmp_path):
    """C5 (PLAN.md change log 2026-12-21 06:00): both TG-PPO variants at 3M frames against DR-G at 3M
    on Hopper, weak and strong, Holm over those 4 only; the 1M claims and cells are untouched, and
    the 3M cells sit beside the thesis's Hopper numbers on rows of their own."""
    weak, strong = "gaussian_std0.01", "gaussian_std0.1"
    base = {"tg_thesis": (1698, 2000), "ppo": (1000, 1000), "ppo-G": (1700, 1000), "ppo-U": (5000, 1000),
            "tg_default": (1500, 1500), "kl_ball": (1500, 1499)}
    returns = {}
    for method, (w, s) in base.items():
        returns[(method, weak)], returns[(method, strong)] = w, s
    _write(tmp_path / "one.csv", returns)
    one = analyze.analyze(tmp_path / "one.csv", {"weak": weak, "strong": strong, "attack": ""}, reps=50)
    long = {"tg_thesis_3M": (3000, 1400), "tg_default_3M": (2000, 1200), "ppo-G_3M": (2000, 1198)}
    for method, (w, s) in long.items():
        returns[(method, weak)], returns[(method, strong)] = w, s
    _write(tmp_path / "both.csv", returns)
    both = analyze.analyze(tmp_path / "both.csv", {"weak": weak, "strong": strong, "attack": ""}, reps=50)
    c5 = {(t["condition"], t["x"]): t for t in both["tests"] if t["claim"] == "C5"}
    assert sorted(c5) == sorted((c, x) for c in (weak, strong) for x in ("tg_thesis_3M", "tg_default_3M"))
    assert all(t["y"] == "ppo-G_3M" and t["family_size"] == 4 == t["family_measured"] for t in c5.values())
    assert c5[(weak, "tg_thesis_3M")]["verdict"] == "agrees"  # 3000 + i vs 2000 + i
    assert c5[(strong, "tg_thesis_3M")]["verdict"] == "agrees"  # 1400 + i vs 1198 + i
    assert c5[(weak, "tg_default_3M")]["verdict"] == "unresolved"  # level
    assert c5[(strong, "tg_default_3M")]["verdict"] == "unresolved"  # 2 apart on a spread of 15
    assert [t for t in both["tests"] if t["claim"] != "C5"] == one["tests"]
    rows = {(r["table"], r["env"], r["method"]): r for r in both["thesis"]}
    assert [r for r in both["thesis"] if not r["method"].endswith("_3M")] == one["thesis"]
    assert {k for k in rows if k[2].endswith("_3M")} == {(t, "Hopper", m) for t in ("5.2", "5.3")
                                                           for m in ("tg_thesis_3M", "ppo-G_3M")}
    cell = rows[("5.3", "Hopper", "tg_thesis_3M")]  # thesis 1392 vs ours 1400 + 7.15, CI +- 2.5
    assert cell["thesis_mean"] == 1392 and cell["ours_mean"] == pytest.approx(1407.15)
    assert cell["verdict"] == "ours higher"
    assert rows[("5.3", "Hopper", "ppo-G_3M")]["verdict"] == "agrees"  # 1204 inside 1205.15 +- 2.5 (t-interval)


def test_the_campaigns_tidy_csv_reads_as_the_evaluations(analyze, tmp_path):
    """``campaign.py collect``'s columns (``method``, ``seed``) give the same agents as the run paths."""
    returns = {("tg_thesis", "gaussian_std0.1"): 1000.0, ("ppo", "gaussian_std0.1"): 990.0}
    _write(tmp_path / "eval.csv", returns)
    with (tmp_path / "eval.csv").open() as f, (tmp_path / "tidy.csv").open("w", newline="") as g:
        w = csv.writer(g)
        w.writerow(["env", "method", "seed", "condition", "return"])
        for r in csv.DictReader(f):
            w.writerow([r["env"], analyze.method_of(r["run"]), Path(r["run"]).name[1:], r["condition"], r["return"]])
    a, b = analyze.read_agents(tmp_path / "eval.csv"), analyze.read_agents(tmp_path / "tidy.csv")
    assert sorted(a) == sorted(b) and len(a) == 2
    for key in a:
        assert sorted(a[key].values()) == sorted(b[key].values()) and len(b[key]) == 15


def test_grid_table_on_hand_computed_points(analyze, tmp_path):
    """Three agents at two grid points: mean, SE, t-interval, median and the nominal fraction by hand."""
    rows = [("tg_thesis", 0, 1.0, 1.0, 100.0), ("tg_thesis", 1, 1.0, 1.0, 110.0), ("tg_thesis", 2, 1.0, 1.0, 130.0),
            ("tg_thesis", 0, 1.2, 0.8, 40.0), ("tg_thesis", 1, 1.2, 0.8, 50.0), ("tg_thesis", 2, 1.2, 0.8, 90.0),
            ("ppo", 0, 1.2, 0.8, 70.0)]
    with (tmp_path / "grid_agents.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env", "method", "seed", "condition", "mass_scale", "friction_scale", "return_mean"])
        for method, seed, mass, friction, ret in rows:
            w.writerow(["Hopper-v4", method, seed, f"m{mass}_f{friction}", mass, friction, ret])
    table = {(r["method"], r["mass_scale"], r["friction_scale"]): r for r in analyze.grid_table(tmp_path / "grid_agents.csv")}
    shifted = table[("tg_thesis", 1.2, 0.8)]
    # 40, 50, 90: mean 60, sample SD sqrt(700) = 26.458, SE 15.275; t(0.975, 2) = 4.3027
    assert shifted["agents"] == 3 and shifted["mean"] == pytest.approx(60.0)
    assert shifted["se_agents"] == pytest.approx((700 / 3) ** 0.5)
    assert shifted["ci_high"] - shifted["mean"] == pytest.approx(4.302653 * (700 / 3) ** 0.5, rel=1e-5)
    assert shifted["median_agent"] == pytest.approx(50.0)
    # nominal mean (100 + 110 + 130) / 3 = 113.33
    assert shifted["of_nominal"] == pytest.approx(60.0 / (340 / 3))
    assert table[("tg_thesis", 1.0, 1.0)]["of_nominal"] == pytest.approx(1.0)
    # one agent, no nominal point run: no interval, no fraction
    lone = table[("ppo", 1.2, 0.8)]
    assert lone["agents"] == 1 and math.isnan(lone["ci_low"]) and math.isnan(lone["of_nominal"])


def test_attack_budget_drops_only_overshooting_attackers(tmp_path):
    """attack_budget.py: an agent's worst case over the attackers within (1 + tol) x radius, the
    overshooting ones dropped (and only they), the test run on both definitions."""
    spec = importlib.util.spec_from_file_location("mujoco_attack_budget", SCRIPT.parent / "attack_budget.py")
    budget = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(budget)
    fields = ("env", "std", "method", "seed", "kl_radius", "kl_check", "return_mean")
    rows = []
    for seed in range(4):
        # tg_default: an overshooting attacker (KL 0.2) sets the worst case 100; within budget 900 + seed
        rows += [("E", 0.01, "tg_default", seed, 0.1, 0.2, 100.0), ("E", 0.01, "tg_default", seed, 0.1, 0.109, 900.0 + seed),
                 ("E", 0.01, "tg_default", seed, 0.1, 0.05, 950.0)]
        rows += [("E", 0.01, "kl_ball", seed, 0.1, 0.1, 500.0 + seed), ("E", 0.01, "kl_ball", seed, 0.1, 0.111, 10.0)]
    path = tmp_path / "attackers.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        w.writerows(rows)
    cases = budget.worst_cases(list(csv.DictReader(path.open())), 0.1)
    assert cases[("E", 0.01, "tg_default")][2] == (100.0, 902.0, 1)
    assert cases[("E", 0.01, "kl_ball")][3] == (10.0, 503.0, 1)
    assert budget.main([str(path), "--out", str(tmp_path), "--tol", "0.1"]) == 0
    tests = list(csv.DictReader((tmp_path / "attack_budget_tests.csv").open()))
    assert len(tests) == 1 and (tests[0]["x"], tests[0]["y"]) == ("tg_default", "kl_ball")
    # all attackers: tg_default's worst (100) vs kl_ball's (10): greater; within budget 900s vs 500s: greater
    assert float(tests[0]["p_greater_all"]) < 0.05 and float(tests[0]["p_greater_within_budget"]) < 0.05
    cells = {r["method"]: r for r in csv.DictReader((tmp_path / "attack_budget.csv").open())}
    assert cells["tg_default"]["attackers_dropped"] == "4" and cells["tg_default"]["agents_changed"] == "4"
    assert float(cells["kl_ball"]["worst_mean_within_budget"]) == 501.5
    with pytest.raises(ValueError, match="every attacker of .* seed 0 overshot"):
        budget.worst_cases([dict(zip(fields, ("E", "0.01", "m", "0", "0.1", "0.5", "1")))], 0.1)


def test_gaps_are_the_differences_of_means_and_their_intervals_shrink_to_them_without_spread(analyze):
    """The extension's exploratory gaps: exact point values; an interval around each; with no spread
    between agents the bootstrap intervals are the point; with spread they are about the normal
    interval of a difference of independent means."""
    weak = "gaussian_std0.01"
    spread = [float(i) for i in range(15)]
    means = {("Hopper-v4", weak, "tg_thesis"): [1000 + v for v in spread],
             ("Hopper-v4", weak, "ppo-G"): [900 + v for v in spread],
             ("Hopper-v4", weak, "tg_thesis_3M"): [1300 + v for v in spread],
             ("Hopper-v4", weak, "ppo-G_3M"): [1000 + v for v in spread]}
    [row] = analyze.gaps(means, {"weak": weak, "strong": "gaussian_std0.1", "attack": ""}, reps=4000)
    assert (row["x"], row["y"], row["condition"]) == ("tg_thesis", "ppo-G", weak)
    assert (row["gap_1M"], row["gap_3M"], row["growth"]) == (100.0, 300.0, 200.0)
    # sd of 0..14 = sqrt(20): SE of a difference of two means of 15 = sqrt(2 * 20 / 15) ~ 1.63, and
    # the bootstrap's SE is sqrt(14/15) of it; growth: four groups, sqrt(2) times that
    se = math.sqrt(2 * 20 / 15 * 14 / 15)
    for name, centre, width in (("gap_1M", 100, se), ("gap_3M", 300, se), ("growth", 200, se * math.sqrt(2))):
        low, high = row[f"{name}_low"], row[f"{name}_high"]
        assert low < centre < high
        assert (high - low) / 2 == pytest.approx(1.96 * width, rel=0.1)
    flat = {k: [v[0]] * 15 for k, v in means.items()}
    [row] = analyze.gaps(flat, {"weak": weak, "strong": "", "attack": ""}, reps=200)
    assert row["gap_1M_low"] == row["gap_1M_high"] == 100.0 and row["growth_low"] == row["growth_high"] == 200.0
    del means[("Hopper-v4", weak, "ppo-G_3M")]  # one group missing: no row
    assert analyze.gaps(means, {"weak": weak, "strong": "", "attack": ""}, reps=200) == []


def test_sweep_pairs_each_agent_with_its_own_weak_noise_mean(analyze, tmp_path):
    """The sweep's ``of_weak`` is the ratio of the same agents' means (PLAN.md change log
    2026-12-21 10:00): with every agent at half its weak return the interval is exactly 0.5 (an
    unpaired resampling would spread it); the weak and strong stds come from the tidy CSV's
    conditions, the others from ``sweep_agents.csv``; P(TG > baseline) at each std."""
    agents = {("Hopper-v4", "gaussian_std0.01", "tg_default"): {"tg_default/s0": [100.0, 100.0],
                                                                  "tg_default/s1": [300.0]},
              ("Hopper-v4", "gaussian_std0.1", "tg_default"): {"tg_default/s0": [10.0], "tg_default/s1": [30.0]},
              ("Hopper-v4", "gaussian_std0.01", "ppo"): {"ppo/s0": [50.0], "ppo/s1": [60.0]},
              ("Hopper-v4", "strongest_kl0.1_std0.01", "ppo"): {"ppo/s0": [1.0]}}  # not Gaussian: left out
    sweep = tmp_path / "sweep_agents.csv"
    with sweep.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["env", "method", "seed", "std", "return_mean"])
        w.writeheader()
        w.writerows([{"env": "Hopper-v4", "method": "tg_default", "seed": 0, "std": "0.05", "return_mean": 50.0},
                     {"env": "Hopper-v4", "method": "tg_default", "seed": 1, "std": "0.05", "return_mean": 150.0},
                     {"env": "Hopper-v4", "method": "ppo", "seed": 0, "std": "0.05", "return_mean": 40.0},
                     {"env": "Hopper-v4", "method": "ppo", "seed": 1, "std": "0.05", "return_mean": 20.0}])
    means = analyze.sweep_agent_means(agents, sweep)
    assert sorted(means) == [("Hopper-v4", "ppo", 0.01), ("Hopper-v4", "ppo", 0.05), ("Hopper-v4", "tg_default", 0.01),
                             ("Hopper-v4", "tg_default", 0.05), ("Hopper-v4", "tg_default", 0.1)]
    cells, poi = analyze.sweep_tables(means, 0.01, reps=500)
    by = {(c["method"], c["std"]): c for c in cells}
    half = by[("tg_default", 0.05)]
    assert (half["mean"], half["median_agent"], half["agents"]) == (100.0, 100.0, 2)
    assert (half["of_weak"], half["of_weak_low"], half["of_weak_high"]) == pytest.approx((0.5, 0.5, 0.5))
    assert by[("tg_default", 0.1)]["of_weak"] == pytest.approx(0.1)
    assert by[("tg_default", 0.01)]["of_weak"] == 1.0
    mixed = by[("ppo", 0.05)]  # 40/50 and 20/60: the ratio of means 60/110, inside [1/3, 0.8]
    assert mixed["of_weak"] == pytest.approx(60 / 110)
    assert 1 / 3 - 1e-12 <= mixed["of_weak_low"] < mixed["of_weak"] < mixed["of_weak_high"] <= 0.8 + 1e-12
    assert [(r["std"], r["x"], r["y"], r["poi"]) for r in poi] == [(0.01, "tg_default", "ppo", 1.0),
                                                                   (0.05, "tg_default", "ppo", 1.0)]


def test_sweep_and_gap_intervals_do_not_move_when_other_groups_are_added(analyze):
    """Each row resamples with its own generator: adding a group (the 3M extension's, sorted before
    Hopper's 1M rows) leaves every other row's bootstrap interval as it was."""
    rng = np.random.default_rng(3)
    means = {("Walker2d-v4", "ppo", s): {f"ppo/s{k}": float(v) for k, v in enumerate(rng.uniform(100, 900, 15))}
             for s in (0.01, 0.05)}
    before, _ = analyze.sweep_tables(means, 0.01, reps=300)
    more = {**means, **{("Hopper-v4", "ppo-G_3M", s): {f"g/s{k}": float(k + 1) for k in range(15)} for s in (0.01, 0.05)}}
    after, _ = analyze.sweep_tables(more, 0.01, reps=300)
    assert [r for r in after if r["env"] == "Walker2d-v4"] == before
    assert before[1]["of_weak_low"] < before[1]["of_weak"] < before[1]["of_weak_high"]
    weak, strong = "gaussian_std0.01", "gaussian_std0.1"
    groups = {(c, m): [float(v) for v in rng.uniform(100, 900, 15)]
              for c in (weak, strong) for m in ("tg_thesis", "ppo-G", "tg_thesis_3M", "ppo-G_3M", "tg_default",
                                                 "tg_default_3M")}
    means_of = {("Hopper-v4", c, m): v for (c, m), v in groups.items()}
    conditions = {"weak": weak, "strong": strong, "attack": ""}
    only = {k: v for k, v in means_of.items() if not k[2].startswith("tg_default")}
    lone = analyze.gaps(only, conditions, reps=300)
    both = [r for r in analyze.gaps(means_of, conditions, reps=300) if r["x"] == "tg_thesis"]
    assert len(lone) == 2 and both == lone
