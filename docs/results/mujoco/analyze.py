"""Every number of docs/results/mujoco/README.md from the tidy per-episode CSV (PLAN.md, "Statistics").

    python docs/results/mujoco/analyze.py docs/results/mujoco/episodes.csv --out docs/results/mujoco

Reads the tidy per-episode CSV that ``campaign.py collect`` writes (a ``method`` column: both TG-PPO
variants are labelled ``tg_ppo`` by the evaluation), or ``torchrl-tg-evaluate``'s own ``episodes.csv``
over the campaign's runs (``<runs>/<env>/<method>/s<seed>``: the method is the run folder's
parent), and writes:

- ``cells.csv``: per (env, condition, method) the agents, mean +- SE across agents, the pooled SE
  over episodes (the thesis's), IQM with its stratified-bootstrap 95% CI, the median agent;
- ``tests.csv``: every pre-registered comparison (claims C1-C4): one-sided Mann-Whitney U on the
  agents' mean returns, P(X > Y) with its bootstrap CI, the Holm-adjusted p within the claim's
  family, and the verdict (*agrees* / *disagrees* / *unresolved*);
- ``summary.csv``: one row per (env, method), one column per condition: "mean +- SE (median
  agent)" across agents, the form of the README's tables (:func:`summary`);
- ``claims.csv``: per claim, over all its environments and per environment, how many of its planned
  comparisons are measured and how many agree, disagree or are unresolved, and the claim's verdict
  (:func:`claims`);
- ``thesis.csv``: each cell of the thesis's Tables 5.2-5.3 beside ours, with its verdict;
- ``grid.csv`` (with ``--grid grid_agents.csv``, the mass x friction phase): per (env, method, grid
  point) the agents, mean +- SE across the agents' mean returns, its 95% t-interval, the median
  agent, and the mean as a fraction of the method's own mean at the nominal point (1.0, 1.0);
- ``sweep.csv`` and ``sweep_poi.csv`` (with ``--sweep sweep_agents.csv``, the exploratory
  noise-level sweep, PLAN.md change log 2026-12-21 10:00): per (env, method, std) the agents' mean
  +- SE, the median agent and the mean as a fraction of the method's weak-noise mean with a paired
  bootstrap interval; per (env, std) P(TG agent > baseline agent) with its interval
  (:func:`sweep_tables`); the weak and strong stds come from the tidy CSV, the others from the sweep;
- ``analysis.md``: the same as Markdown tables.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import statistics
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

ENV_NAMES = {"Walker2d-v4": "Walker2d", "Hopper-v4": "Hopper", "HalfCheetah-v4": "HalfCheetah"}
#: the thesis's Tables 5.2 (weak, std 0.01) and 5.3 (strong, std 0.1): mean, pooled SE
THESIS = {
    "weak": {"ppo-U": {"Walker2d": (2473, 75), "Hopper": (1310, 33), "HalfCheetah": (1888, 37)},
             "ppo-G": {"Walker2d": (2214, 66), "Hopper": (1438, 31), "HalfCheetah": (1729, 23)},
             "tg_thesis": {"Walker2d": (2200, 35), "Hopper": (1698, 24), "HalfCheetah": (2101, 28)}},
    "strong": {"ppo-U": {"Walker2d": (1815, 64), "Hopper": (1061, 27), "HalfCheetah": (1271, 19)},
               "ppo-G": {"Walker2d": (1850, 62), "Hopper": (1204, 26), "HalfCheetah": (1154, 15)},
               "tg_thesis": {"Walker2d": (1878, 31), "Hopper": (1392, 21), "HalfCheetah": (1288, 14)}},
}
BASELINES = ("ppo", "ppo-G", "ppo-U")
ALPHA = 0.05


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error control), in the input's order.

    Examples:
        >>> [round(p, 3) for p in holm([0.01, 0.04, 0.03])]
        [0.03, 0.06, 0.06]
    """
    order = sorted(range(len(pvalues)), key=lambda i: pvalues[i])
    out = [0.0] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(pvalues) - rank) * pvalues[i]))
        out[i] = running
    return out


def one_sided_mwu(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """``(p greater, p less)``: one-sided Mann-Whitney U tests of H1 ``X > Y`` and of H1 ``X < Y``."""
    from scipy.stats import mannwhitneyu

    return (float(mannwhitneyu(x, y, alternative="greater").pvalue),
            float(mannwhitneyu(x, y, alternative="less").pvalue))


def verdict(p_greater_adj: float, p_less_adj: float) -> str:
    """*agrees* if the claimed direction (X > Y) is resolved, *disagrees* if the opposite is, else
    *unresolved* (PLAN.md, "Statistics").

    Examples:
        >>> verdict(0.01, 1.0), verdict(1.0, 0.01), verdict(0.2, 0.3)
        ('agrees', 'disagrees', 'unresolved')
    """
    if p_greater_adj < ALPHA:
        return "agrees"
    if p_less_adj < ALPHA:
        return "disagrees"
    return "unresolved"


def method_of(run: str) -> str:
    """The campaign method of a run path ``.../<env>/<method>/s<seed>``."""
    parts = Path(run).parts
    return parts[-2] if parts[-1].startswith("s") and parts[-1][1:].isdigit() else parts[-1]


def read_agents(path: Path) -> dict[tuple[str, str, str], dict[str, list[float]]]:
    """``(env, condition, method) -> {agent: [episode returns]}``, from the campaign's tidy CSV
    (``campaign.py collect``: ``method`` and ``seed`` columns) or from ``torchrl-tg-evaluate``'s
    (the method read from the ``run`` folder)."""
    out: dict[tuple[str, str, str], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    with path.open() as f:
        for row in csv.DictReader(f):
            if row.get("method"):
                method, agent = row["method"], f"{row['method']}/s{row['seed']}"
            else:
                method, agent = method_of(row["run"]), row["run"]
            out[(row["env"], row["condition"], method)][agent].append(float(row["return"]))
    return out


def comparisons(conditions: dict[str, str]) -> list[tuple[str, str, str, str, str]]:
    """The pre-registered comparisons ``(claim, env, condition, method X, method Y)``; ``conditions``
    maps ``weak``/``strong``/``attack`` to the evaluation's condition names."""
    out = []
    for env in ENV_NAMES:
        for base in BASELINES:
            out.append(("C1", env, conditions["strong"], "tg_thesis", base))
            out.append(("C2", env, conditions["weak"], "tg_thesis", base))
            for cond in ("weak", "strong"):
                out.append(("C3", env, conditions[cond], "tg_default", base))
        for cond in ("strong", "attack"):
            if conditions.get(cond):
                out.append(("C4", env, conditions[cond], "tg_default", "kl_ball"))
    # C5: C1-C3's Hopper comparisons against DR-G at the thesis's 3M frames (its own Holm family)
    for x in ("tg_thesis_3M", "tg_default_3M"):
        for cond in ("strong", "weak"):
            out.append(("C5", "Hopper-v4", conditions[cond], x, "ppo-G_3M"))
    return out


def analyze(episodes: Path, conditions: dict[str, str], *, reps: int = 2000,
            grid: Path | None = None, sweep: Path | None = None) -> dict[str, list[dict]]:
    """Every table from ``episodes`` (see the module docstring); with ``grid`` (``grid_agents.csv``)
    also the grid's (:func:`grid_table`), with ``sweep`` (``sweep_agents.csv``) the sweep's two, its
    weak std read from ``conditions["weak"]``."""
    from torchrl_tg.evaluation.aggregate import (
        agent_stats,
        iqm_interval,
        probability_of_improvement,
    )

    agents = read_agents(episodes)
    cells = []
    for (env, cond, method), per in sorted(agents.items()):
        means = [sum(v) / len(v) for v in per.values()]
        iqm, low, high = iqm_interval(means, reps=reps)
        cells.append({"env": env, "condition": cond, "method": method, **agent_stats(per),
                      "iqm": iqm, "iqm_low": low, "iqm_high": high})
    means_of = {(c["env"], c["condition"], c["method"]): [sum(v) / len(v) for v in agents[(c["env"], c["condition"], c["method"])].values()]
                for c in cells}
    tests = []
    for claim, env, cond, x, y in comparisons(conditions):
        if (env, cond, x) not in means_of or (env, cond, y) not in means_of:
            continue
        a, b = means_of[(env, cond, x)], means_of[(env, cond, y)]
        p_gt, p_lt = one_sided_mwu(a, b)
        poi, poi_low, poi_high = probability_of_improvement(a, b, reps=reps)
        tests.append({"claim": claim, "env": env, "condition": cond, "x": x, "y": y, "n_x": len(a), "n_y": len(b),
                      "mean_x": sum(a) / len(a), "mean_y": sum(b) / len(b), "p_greater": p_gt, "p_less": p_lt,
                      "poi": poi, "poi_low": poi_low, "poi_high": poi_high})
    planned = comparisons(conditions)
    for claim in sorted({t["claim"] for t in tests}):
        family = [t for t in tests if t["claim"] == claim]
        # the correction is over the claim's whole planned family: a comparison not measured yet
        # counts as p = 1, so an interim table never resolves what the full one would not
        pad = [1.0] * (sum(c[0] == claim for c in planned) - len(family))
        adj_gt = holm([t["p_greater"] for t in family] + pad)
        adj_lt = holm([t["p_less"] for t in family] + pad)
        for t, pg, pl in zip(family, adj_gt, adj_lt):
            t["family_size"], t["family_measured"] = len(family) + len(pad), len(family)
            t["p_greater_holm"], t["p_less_holm"] = pg, pl
            t["verdict"] = verdict(pg, pl)
    thesis = []
    by_cell = {(c["env"], c["condition"], c["method"]): c for c in cells}
    for level, table in THESIS.items():
        for method, per_env in table.items():
            for env_id, name in ENV_NAMES.items():
                mean, se = per_env[name]
                ours = by_cell.get((env_id, conditions[level], method))
                row = {"table": "5.2" if level == "weak" else "5.3", "env": name, "method": method,
                       "thesis_mean": mean, "thesis_se_pooled": se}
                long = by_cell.get((env_id, conditions[level], f"{method}_3M"))
                if ours is not None:
                    row.update(_ours(ours, mean))
                thesis.append(row)
                if long is not None:  # the 3M-frame extension's cell (PLAN.md), on its own row
                    thesis.append({**row, "method": f"{method}_3M", **_ours(long, mean)})
    tables = {"cells": cells, "summary": summary(cells, conditions), "tests": tests,
              "claims": claims(tests, planned), "thesis": thesis,
              "gaps": gaps(means_of, conditions, reps=reps)}
    if grid is not None:
        tables["grid"] = grid_table(grid)
    if sweep is not None:
        weak = _GAUSSIAN.match(conditions["weak"])
        tables["sweep"], tables["sweep_poi"] = sweep_tables(
            sweep_agent_means(agents, sweep), float(weak.group(1)) if weak else 0.01, reps=reps)
    return tables


#: the README tables' rows: the two TG-PPO variants first, then the baselines, the control and the
#: 3M extension (``figures.METHODS`` keeps PLAN.md's own order, vanilla PPO first)
METHOD_ORDER = ("tg_thesis", "tg_default", "ppo-G", "ppo-U", "ppo", "kl_ball",
                "tg_thesis_3M", "tg_default_3M", "ppo-G_3M")


def summary(cells: list[dict], conditions: dict[str, str]) -> list[dict]:
    """Per (env, method): each condition's cell as "mean +- SE (median agent)", rounded to whole
    returns, with the agents' count where it is not 15; the weak and strong conditions first, then
    the others (the attacks) by name; a condition the method was not measured under is empty."""
    named = [conditions["weak"], conditions["strong"]]
    conds = named + sorted({c["condition"] for c in cells} - set(named))
    by = {(c["env"], c["method"], c["condition"]): c for c in cells}
    rank = {m: i for i, m in enumerate(METHOD_ORDER)}
    out = []
    for env, method in sorted({(c["env"], c["method"]) for c in cells},
                              key=lambda k: (list(ENV_NAMES).index(k[0]) if k[0] in ENV_NAMES else len(ENV_NAMES),
                                             rank.get(k[1], len(rank)), k)):
        row = {"env": env, "method": method}
        for cond in conds:
            c = by.get((env, method, cond))
            row[cond] = "" if c is None else (
                f"{c['mean']:.0f} +- {c['se_agents']:.0f} ({c['median_agent']:.0f})"
                + ("" if c["agents"] == 15 else f" [{c['agents']} agents]"))
        out.append(row)
    return out


def claims(tests: list[dict], planned: list[tuple[str, str, str, str, str]]) -> list[dict]:
    """Each claim's verdict from its comparisons (PLAN.md change log 2026-12-21 07:50). A claim
    says "in each of" its comparisons, so over a scope (all its environments, or one): *agrees* if
    every planned comparison is measured and agrees, *disagrees* if any measured one disagrees,
    *unresolved* otherwise (``measured`` < ``planned`` says whether data are still missing)."""
    out = []
    for claim in dict.fromkeys(c[0] for c in planned):
        envs = list(dict.fromkeys(c[1] for c in planned if c[0] == claim))
        for scope in ["all", *envs]:
            n = sum(c[0] == claim and scope in ("all", c[1]) for c in planned)
            got = [t for t in tests if t["claim"] == claim and scope in ("all", t["env"])]
            count = {v: sum(t["verdict"] == v for t in got) for v in ("agrees", "disagrees", "unresolved")}
            verdict = ("disagrees" if count["disagrees"] else
                       "agrees" if count["agrees"] == n else "unresolved")
            out.append({"claim": claim, "scope": scope, "planned": n, "measured": len(got), **count,
                        "verdict": verdict})
    return out


def gaps(means_of: dict[tuple[str, str, str], list[float]], conditions: dict[str, str], *,
         reps: int = 2000, seed: int = 0) -> list[dict]:
    """The 3M-frame extension's exploratory question (PLAN.md change log 2026-12-21 06:00): does a
    TG-PPO variant's lead over DR-G grow with training? Per Hopper condition and variant with all
    four groups measured: ``gap_1M`` = mean(TG) - mean(DR-G) at 1M frames, ``gap_3M`` the same at
    3M, ``growth`` = gap_3M - gap_1M, each with a 95% percentile bootstrap interval (the agents of
    each of the four groups resampled independently, ``reps`` times). No test: descriptive."""
    import numpy as np

    out = []
    for level in ("weak", "strong", "attack"):
        cond = conditions.get(level)
        for x in ("tg_thesis", "tg_default"):
            keys = [("Hopper-v4", cond, m) for m in (x, "ppo-G", f"{x}_3M", "ppo-G_3M")]
            if not cond or not all(k in means_of for k in keys):
                continue
            groups = [np.asarray(means_of[k], np.float64) for k in keys]
            rng = np.random.default_rng(seed)  # per row: a row's intervals do not depend on the others
            boot = [g[rng.integers(0, len(g), (reps, len(g)))].mean(axis=1) for g in groups]
            row = {"env": "Hopper-v4", "condition": cond, "x": x, "y": "ppo-G"}
            for name, (i, j) in (("gap_1M", (0, 1)), ("gap_3M", (2, 3))):
                row[name] = groups[i].mean() - groups[j].mean()
                row[f"{name}_low"], row[f"{name}_high"] = np.percentile(boot[i] - boot[j], [2.5, 97.5])
            row["growth"] = row["gap_3M"] - row["gap_1M"]
            row["growth_low"], row["growth_high"] = np.percentile(
                (boot[2] - boot[3]) - (boot[0] - boot[1]), [2.5, 97.5])
            out.append({k: float(v) if isinstance(v, np.floating) else v for k, v in row.items()})
    return out


def _ours(cell: dict, thesis_mean: float) -> dict:
    """Our cell beside a thesis number: our mean, its CI and SEs, and the verdict (PLAN.md)."""
    inside = cell["ci_low"] <= thesis_mean <= cell["ci_high"]
    return {"ours_mean": cell["mean"], "ours_ci_low": cell["ci_low"], "ours_ci_high": cell["ci_high"],
            "ours_se_agents": cell["se_agents"], "ours_se_pooled": cell["se_pooled"],
            "verdict": "agrees" if inside else ("ours lower" if cell["mean"] < thesis_mean else "ours higher")}


def grid_table(path: Path) -> list[dict]:
    """Per (env, method, mass scale, friction scale): the agents' mean returns summarised as the
    cells are (mean +- SE across agents, the t-interval, the median agent), and ``of_nominal``, the
    mean over the method's mean at the unshifted point (1.0, 1.0), where that point was run."""
    from torchrl_tg.evaluation.aggregate import t_quantile_975
    from torchrl_tg.stats import sample_stats

    per: dict[tuple[str, str, float, float], list[float]] = defaultdict(list)
    with path.open() as f:
        for r in csv.DictReader(f):
            per[(r["env"], r["method"], float(r["mass_scale"]), float(r["friction_scale"]))].append(
                float(r["return_mean"]))
    rows = []
    for (env, method, mass, friction), means in sorted(per.items()):
        a = sample_stats(means)
        half = t_quantile_975(a.n - 1) * a.sem if a.n > 1 else math.nan
        nominal = per.get((env, method, 1.0, 1.0))
        rows.append({"env": env, "method": method, "mass_scale": mass, "friction_scale": friction, "agents": a.n,
                     "mean": a.mean, "se_agents": a.sem, "ci_low": a.mean - half, "ci_high": a.mean + half,
                     "median_agent": statistics.median(means),
                     "of_nominal": a.mean / (sum(nominal) / len(nominal)) if nominal else math.nan})
    return rows


#: the sweep's exploratory comparisons (PLAN.md change log 2026-12-21 10:00): each TG-PPO variant
#: against each baseline, the default also against its control, and the 3M groups against DR-G at 3M
SWEEP_PAIRS = (*((x, y) for x in ("tg_thesis", "tg_default") for y in BASELINES), ("tg_default", "kl_ball"),
               ("tg_thesis_3M", "ppo-G_3M"), ("tg_default_3M", "ppo-G_3M"))
_GAUSSIAN = re.compile(r"^gaussian_std([0-9.]+)$")


def sweep_agent_means(agents: dict[tuple[str, str, str], dict[str, list[float]]],
                      sweep: Path) -> dict[tuple[str, str, float], dict[str, float]]:
    """``(env, method, std) -> {agent: mean return}`` under Gaussian velocity noise: the tidy CSV's
    Gaussian conditions (``agents``, :func:`read_agents`: the weak and the strong std) and the
    sweep's per-agent means (``sweep``: ``sweep_agents.csv``); agents are named as
    :func:`read_agents` names them (``method/s<seed>``), so each agent pairs across stds."""
    out: dict[tuple[str, str, float], dict[str, float]] = defaultdict(dict)
    for (env, cond, method), per in agents.items():
        m = _GAUSSIAN.match(cond)
        if m:
            out[(env, method, float(m.group(1)))] = {a: sum(v) / len(v) for a, v in per.items()}
    with sweep.open() as f:
        for r in csv.DictReader(f):
            out[(r["env"], r["method"], float(r["std"]))][f"{r['method']}/s{r['seed']}"] = float(r["return_mean"])
    return out


def sweep_tables(means: dict[tuple[str, str, float], dict[str, float]], weak_std: float = 0.01, *,
                 reps: int = 2000, seed: int = 0) -> tuple[list[dict], list[dict]]:
    """The noise-level sweep's two tables from :func:`sweep_agent_means`: the cells (per env, method
    and std: agents, mean +- SE across agents, the median agent, and ``of_weak``, the mean over the
    same agents' mean at ``weak_std``, with a 95% percentile interval from resampling the agents,
    paired across the two stds, ``reps`` times) and P(X agent > Y agent) for :data:`SWEEP_PAIRS` at
    every std both were measured at. Descriptive: no test, no correction (PLAN.md)."""
    import numpy as np

    from torchrl_tg.evaluation.aggregate import probability_of_improvement
    from torchrl_tg.stats import sample_stats

    cells = []
    for (env, method, std), per in sorted(means.items()):
        a = sample_stats(list(per.values()))
        row = {"env": env, "method": method, "std": std, "agents": a.n, "mean": a.mean, "se_agents": a.sem,
               "median_agent": statistics.median(per.values())}
        weak = means.get((env, method, weak_std))
        shared = sorted(set(per) & set(weak or {}))
        if shared:
            x = np.array([per[k] for k in shared])
            w = np.array([weak[k] for k in shared])
            # a generator per row, so that a row's interval does not move when groups are added
            idx = np.random.default_rng(seed).integers(0, len(shared), (reps, len(shared)))
            ratio = x[idx].mean(axis=1) / w[idx].mean(axis=1)
            row["of_weak"] = float(x.mean() / w.mean())
            row["of_weak_low"], row["of_weak_high"] = (float(v) for v in np.percentile(ratio, [2.5, 97.5]))
        cells.append(row)
    poi = []
    for env, std in sorted({(e, s) for e, _, s in means}):
        for x, y in SWEEP_PAIRS:
            if (env, x, std) in means and (env, y, std) in means:
                a, b = list(means[(env, x, std)].values()), list(means[(env, y, std)].values())
                p, lo, hi = probability_of_improvement(a, b, reps=reps)
                poi.append({"env": env, "std": std, "x": x, "y": y, "n_x": len(a), "n_y": len(b),
                            "mean_x": sum(a) / len(a), "mean_y": sum(b) / len(b),
                            "poi": p, "poi_low": lo, "poi_high": hi})
    return cells, poi


def _fmt(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else (f"{v:.3g}" if abs(v) < 1 else f"{v:.1f}")
    return str(v)


def _columns(rows: list[dict]) -> list[str]:
    """Every key of ``rows`` in first-seen order (a thesis cell with no data yet has fewer)."""
    return list(dict.fromkeys(k for r in rows for k in r))


def markdown(tables: dict[str, list[dict]]) -> str:
    lines = ["# MuJoCo experiment: analysis (generated by analyze.py)", ""]
    for name, rows in tables.items():
        if not rows:
            continue
        cols = _columns(rows)
        lines += [f"## {name}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import sys

    sys.path.insert(0, str(ROOT))
    from torchrl_tg.evaluation.aggregate import write_csv

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("episodes", type=Path)
    p.add_argument("--out", type=Path, default=Path(__file__).parent)
    p.add_argument("--weak", default="gaussian_std0.01", help="the weak condition's name in episodes.csv")
    p.add_argument("--strong", default="gaussian_std0.1", help="the strong condition's name")
    p.add_argument("--attack", default="", help="the worst-case attack condition's name (C4)")
    p.add_argument("--grid", type=Path, default=None, help="the grid phase's per-agent CSV (grid_agents.csv)")
    p.add_argument("--sweep", type=Path, default=None,
                   help="the noise-level sweep's per-agent CSV (sweep_agents.csv)")
    p.add_argument("--reps", type=int, default=2000)
    a = p.parse_args(argv)
    tables = analyze(a.episodes, {"weak": a.weak, "strong": a.strong, "attack": a.attack}, reps=a.reps,
                     grid=a.grid, sweep=a.sweep)
    a.out.mkdir(parents=True, exist_ok=True)
    for name, rows in tables.items():
        if rows:
            write_csv(a.out / f"{name}.csv", rows, _columns(rows))
    (a.out / "analysis.md").write_text(markdown(tables))
    print(markdown(tables))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
