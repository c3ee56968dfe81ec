"""Statistics of an ``episodes.csv``: the thesis's, the pooled one, and rliable's IQM and P(X > Y).

For each (env, condition, algorithm) with agents (runs) ``i = 1..n`` of ``m_i`` episodes:

- ``mean`` +- ``se_agents``: the mean over agents of each agent's mean return, and the standard
  error *across agents* (sample std of the n agent means / sqrt(n)). The thesis states this
  ("15 agents x 50 episodes", mean +- SE across agents).
- ``pooled_mean`` +- ``se_pooled``: the mean and standard error of all ``sum m_i`` episodes pooled
  (sample std / sqrt(total episodes)). This is much smaller when episodes of one agent agree; the
  thesis's tables' errors (e.g. Hopper 1698 +- 24) are of this size (docs/evaluation.md).
- ``iqm`` [``iqm_low``, ``iqm_high``]: the interquartile mean of the agents' mean returns with a
  stratified-bootstrap 95% confidence interval (rliable, Agarwal et al. 2021).
- ``median_agent``: the median of the agents' mean returns (SA-PPO's and ATLA's convention: the
  median agent of several trained ones), and ``ci_low``/``ci_high``: the 95% Student-t confidence
  interval of the agents' mean, ``mean +- t_{0.975, n-1} se_agents`` (per condition, so per grid
  point of the parameter shifts).
- :func:`probability_of_improvement`: P(X > Y) of a random agent of algorithm X over one of Y in
  the same env and condition (rliable's Mann-Whitney statistic), with its bootstrap 95% CI.

Examples:
    >>> from torchrl_tg.evaluation.aggregate import agent_stats
    >>> s = agent_stats({"a": [1.0, 3.0], "b": [5.0, 7.0]})
    >>> s["mean"], s["se_agents"], s["pooled_mean"], round(s["se_pooled"], 6)
    (4.0, 2.0, 4.0, 1.290994)
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import warnings
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_tg.stats import sample_stats

SUMMARY_COLUMNS = ("env", "condition", "kind", "noise", "std", "mass_scale", "friction_scale", "kl_radius",
                   "kl_reached", "algorithm", "selection", "agents", "episodes", "mean", "se_agents",
                   "pooled_mean", "se_pooled", "iqm", "iqm_low", "iqm_high", "median_agent", "ci_low", "ci_high")
POI_COLUMNS = ("env", "condition", "algorithm_x", "algorithm_y", "poi", "poi_low", "poi_high")
SHIFT_COLUMNS = ("env", "algorithm", "grid_points", "shift_mean", "shift_worst", "worst_condition")


def agent_stats(per_agent: Mapping[str, Sequence[float]]) -> dict[str, float]:
    """``mean``/``se_agents`` over the agents' means and ``pooled_mean``/``se_pooled`` over episodes."""
    means = [sum(v) / len(v) for v in per_agent.values()]
    pooled = [x for v in per_agent.values() for x in v]
    a, p = sample_stats(means), sample_stats(pooled)
    half = t_quantile_975(a.n - 1) * a.sem if a.n > 1 else math.nan
    return {"agents": a.n, "episodes": p.n, "mean": a.mean, "se_agents": a.sem,
            "pooled_mean": p.mean, "se_pooled": p.sem, "median_agent": float(np.median(means)),
            "ci_low": a.mean - half, "ci_high": a.mean + half}


def t_quantile_975(dof: int) -> float:
    """The 0.975 quantile of Student's t with ``dof`` degrees of freedom (scipy's).

    Examples:
        >>> round(t_quantile_975(2), 4), round(t_quantile_975(14), 4)
        (4.3027, 2.1448)
    """
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


def _rliable():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rliable import library as rly
        from rliable import metrics
    return rly, metrics


@contextlib.contextmanager
def _seeded_numpy(seed: int):
    """Seed numpy's global generator for the block, then restore it.

    rliable's stratified bootstraps (1.2.0) draw their resampling indices with ``np.random.choice``,
    so the ``random_state`` they pass to ``arch`` does not make them reproducible: without this,
    the same ``episodes.csv`` gave different confidence intervals on every aggregation.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_interval(scores: Sequence[float], *, reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``(iqm, low, high)`` of per-agent scores: rliable's IQM and stratified-bootstrap 95% CI."""
    rly, metrics = _rliable()
    x = np.asarray(scores, dtype=float).reshape(-1, 1)
    with warnings.catch_warnings(), _seeded_numpy(seed):  # arch's FutureWarning about RandomState
        warnings.simplefilter("ignore")
        point, interval = rly.get_interval_estimates(
            {"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps,
            random_state=np.random.RandomState(seed))
    lo, hi = np.ravel(interval["x"])
    return float(np.ravel(point["x"])[0]), float(lo), float(hi)


def probability_of_improvement(x: Sequence[float], y: Sequence[float], *, reps: int = 2000,
                               seed: int = 0) -> tuple[float, float, float]:
    """``(P(X > Y), low, high)`` between two sets of agent scores (ties count 1/2), rliable's."""
    rly, metrics = _rliable()
    xs = np.asarray(x, dtype=float).reshape(-1, 1)
    ys = np.asarray(y, dtype=float).reshape(-1, 1)
    with warnings.catch_warnings(), _seeded_numpy(seed):
        warnings.simplefilter("ignore")
        point, interval = rly.get_interval_estimates(
            {"xy": [xs, ys]}, metrics.probability_of_improvement, reps=reps,
            random_state=np.random.RandomState(seed))
    lo, hi = np.ravel(interval["xy"])
    return float(np.ravel(point["xy"])[0]), float(lo), float(hi)


def _f(v: Any) -> float:
    return float(v) if v not in ("", None) else math.nan


def aggregate(rows: Sequence[Mapping[str, Any]], *, reps: int = 2000, seed: int = 0) -> dict[str, list[dict]]:
    """Summary, probability-of-improvement and parameter-shift tables of per-episode rows.

    Returns:
        ``{"summary": [...], "poi": [...], "shift": [...]}``, rows with :data:`SUMMARY_COLUMNS`,
        :data:`POI_COLUMNS` and :data:`SHIFT_COLUMNS` (``shift_worst`` is the lowest grid point's
        ``mean``).
    """
    groups: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    first: dict[tuple, Mapping[str, Any]] = {}
    kl: dict[tuple, dict[str, float]] = defaultdict(dict)
    order: list[tuple] = []
    for r in rows:
        key = (r["env"], r["condition"], r["algorithm"])
        if key not in first:
            first[key] = r
            order.append(key)
        groups[key][r["run"]].append(float(r["return"]))
        if r.get("kl_reached") not in ("", None):
            kl[key][r["run"]] = float(r["kl_reached"])
    summary = []
    for key in order:
        r = first[key]
        per_agent = groups[key]
        s = agent_stats(per_agent)
        iqm, lo, hi = iqm_interval([sum(v) / len(v) for v in per_agent.values()], reps=reps, seed=seed)
        kls = list(kl[key].values())
        summary.append({
            "env": key[0], "condition": key[1], "kind": r.get("kind", ""), "noise": r.get("noise", ""),
            "std": r.get("std", ""), "mass_scale": r.get("mass_scale", ""),
            "friction_scale": r.get("friction_scale", ""), "kl_radius": r.get("kl_radius", ""),
            "kl_reached": sum(kls) / len(kls) if kls else "", "algorithm": key[2],
            "selection": r.get("selection", ""), **s, "iqm": iqm, "iqm_low": lo, "iqm_high": hi,
        })
    poi = []
    cells: dict[tuple, list[str]] = defaultdict(list)
    for env, cond, alg in order:
        cells[(env, cond)].append(alg)
    for (env, cond), algs in cells.items():
        for ax in algs:
            for ay in algs:
                if ax == ay:
                    continue
                sx = [sum(v) / len(v) for v in groups[(env, cond, ax)].values()]
                sy = [sum(v) / len(v) for v in groups[(env, cond, ay)].values()]
                p, lo, hi = probability_of_improvement(sx, sy, reps=reps, seed=seed)
                poi.append({"env": env, "condition": cond, "algorithm_x": ax, "algorithm_y": ay,
                            "poi": p, "poi_low": lo, "poi_high": hi})
    shift = []
    by_alg: dict[tuple, list[dict]] = defaultdict(list)
    for s in summary:
        if s["kind"] == "shift":
            by_alg[(s["env"], s["algorithm"])].append(s)
    for (env, alg), cells_ in by_alg.items():
        worst = min(cells_, key=lambda c: c["mean"])
        shift.append({"env": env, "algorithm": alg, "grid_points": len(cells_),
                      "shift_mean": sum(c["mean"] for c in cells_) / len(cells_),
                      "shift_worst": worst["mean"], "worst_condition": worst["condition"]})
    return {"summary": summary, "poi": poi, "shift": shift}


def _fmt(x: Any, digits: int = 1) -> str:
    x = _f(x)
    return "n/a" if math.isnan(x) else f"{x:.{digits}f}"


def markdown(tables: Mapping[str, list[dict]]) -> str:
    """The tables as Markdown: one summary table per env, then P(X > Y) and parameter shifts."""
    lines: list[str] = []
    envs = list(dict.fromkeys(s["env"] for s in tables["summary"]))
    for env in envs:
        sel = ", ".join(sorted({str(s["selection"]) for s in tables["summary"] if s["env"] == env}))
        lines += [f"## {env}", "", f"Policy selection: {sel}.", "",
                  "| condition | algorithm | agents x episodes | mean +- SE (agents) | mean +- SE (pooled episodes) "
                  "| IQM [95% CI] | median agent | attacker KL reached |",
                  "|---|---|---|---|---|---|---|---|"]
        for s in tables["summary"]:
            if s["env"] != env:
                continue
            kl = _fmt(s["kl_reached"], 4) if s["kl_reached"] != "" else ""
            lines.append(
                f"| {s['condition']} | {s['algorithm']} | {s['agents']} x {s['episodes'] // max(s['agents'], 1)} "
                f"| {_fmt(s['mean'])} +- {_fmt(s['se_agents'])} | {_fmt(s['pooled_mean'])} +- {_fmt(s['se_pooled'])} "
                f"| {_fmt(s['iqm'])} [{_fmt(s['iqm_low'])}, {_fmt(s['iqm_high'])}] | {_fmt(s['median_agent'])} | {kl} |")
        lines.append("")
    if tables["poi"]:
        lines += ["## Probability of improvement P(X > Y) [95% CI]", "",
                  "| env | condition | X | Y | P(X > Y) |", "|---|---|---|---|---|"]
        for p in tables["poi"]:
            lines.append(f"| {p['env']} | {p['condition']} | {p['algorithm_x']} | {p['algorithm_y']} "
                         f"| {_fmt(p['poi'], 2)} [{_fmt(p['poi_low'], 2)}, {_fmt(p['poi_high'], 2)}] |")
        lines.append("")
    if tables["shift"]:
        lines += ["## Parameter shifts (mass x friction grid): mean and worst grid point", "",
                  "| env | algorithm | grid points | mean over grid | worst | worst point |",
                  "|---|---|---|---|---|---|"]
        for s in tables["shift"]:
            lines.append(f"| {s['env']} | {s['algorithm']} | {s['grid_points']} | {_fmt(s['shift_mean'])} "
                         f"| {_fmt(s['shift_worst'])} | {s['worst_condition']} |")
        lines.append("")
    return "\n".join(lines)


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> Path:
    """Writes ``rows`` to the CSV file ``path`` (columns: ``columns``, else the first row's keys).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from torchrl_tg.evaluation.aggregate import write_csv
        >>> p = write_csv(Path(tempfile.mkdtemp()) / "runs.csv", [{"run": "a", "return": 1.5}])
        >>> p.read_text().splitlines()
        ['run,return', 'a,1.5']
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:  # written beside and renamed over: a kill mid-write leaves the old file whole
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(columns if columns is not None else rows[0]))
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_tables(tables: Mapping[str, list[dict]], out: str | Path) -> None:
    """``summary.csv``, ``poi.csv``, ``shift.csv`` and ``summary.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name, cols in (("summary", SUMMARY_COLUMNS), ("poi", POI_COLUMNS), ("shift", SHIFT_COLUMNS)):
        write_csv(out / f"{name}.csv", tables[name], cols)
    (out / "summary.md").write_text(markdown(tables))


def strongest_of(attacker_rows: Sequence[Mapping[str, Any]]) -> dict[str, list[dict]]:
    """The strongest-of-attacks tables of ``attackers.csv`` rows
    (:mod:`torchrl_tg.evaluation.strongest_attack`): per agent the lowest attacker mean, per
    method its statistics across agents.

    Rows with a true ``diverged`` (an attacker whose training left non-finite parameters: no return)
    are counted (``diverged``) and left out of the rest.

    Returns:
        ``{"agents": [...], "methods": [...]}``. ``agents``: per (env, condition, algorithm, run) the
        ``worst`` return (the minimum over its attackers' means), the ``worst_attacker``
        (``<family>_r<restart>``), each family's best (lowest) mean (``worst_<family>``), and the
        attackers' reached KL range (``kl_min``, ``kl_max``: ``kl_check``). ``methods``: per (env,
        condition, algorithm) the agents' ``worst`` as ``mean``, ``se_agents``, ``median_agent``,
        95% t interval (:func:`agent_stats`), the per-family means across agents and how many agents
        each family was the strongest attacker of (``strongest_<family>``).

    Examples:
        >>> rows = [{"env": "E", "condition": "c", "algorithm": "a", "run": r, "family": f, "restart": 0,
        ...          "return_mean": v, "kl_check": 0.1}
        ...         for r, f, v in [("x", "si", 5.0), ("x", "sd", 3.0), ("y", "si", 1.0), ("y", "sd", 2.0)]]
        >>> t = strongest_of(rows)
        >>> [(a["run"], a["worst"], a["worst_attacker"]) for a in t["agents"]]
        [('x', 3.0, 'sd_r0'), ('y', 1.0, 'si_r0')]
        >>> m = t["methods"][0]
        >>> m["mean"], m["median_agent"], m["strongest_si"], m["strongest_sd"]
        (2.0, 2.0, 1, 1)
    """
    by_agent: dict[tuple, list[Mapping[str, Any]]] = defaultdict(list)
    for r in attacker_rows:
        by_agent[(r["env"], r["condition"], r["algorithm"], r["run"])].append(r)
    families = list(dict.fromkeys(str(r["family"]) for r in attacker_rows))
    agents = []
    for (env, cond, alg, run), all_rs in by_agent.items():
        rs = [r for r in all_rs if str(r.get("diverged") or 0) in ("0", "False")]
        if not rs:
            raise ValueError(f"strongest_of: every attacker of {run} ({cond}) diverged; no worst case")
        worst = min(rs, key=lambda r: float(r["return_mean"]))
        kls = [float(r["kl_check"]) for r in rs if r.get("kl_check") not in ("", None)]
        row = {"env": env, "condition": cond, "algorithm": alg, "run": run, "attackers": len(rs),
               "diverged": len(all_rs) - len(rs),
               "worst": float(worst["return_mean"]), "worst_attacker": f"{worst['family']}_r{worst['restart']}",
               "kl_min": min(kls) if kls else math.nan, "kl_max": max(kls) if kls else math.nan}
        for f in families:
            vals = [float(r["return_mean"]) for r in rs if str(r["family"]) == f]
            row[f"worst_{f}"] = min(vals) if vals else math.nan
        agents.append(row)
    by_method: dict[tuple, list[dict]] = defaultdict(list)
    for a in agents:
        by_method[(a["env"], a["condition"], a["algorithm"])].append(a)
    methods = []
    for (env, cond, alg), rs in by_method.items():
        s = agent_stats({a["run"]: [a["worst"]] for a in rs})
        row = {"env": env, "condition": cond, "algorithm": alg, "agents": s["agents"], "mean": s["mean"],
               "se_agents": s["se_agents"], "median_agent": s["median_agent"], "ci_low": s["ci_low"],
               "ci_high": s["ci_high"], "kl_min": min(a["kl_min"] for a in rs),
               "kl_max": max(a["kl_max"] for a in rs)}
        for f in families:
            row[f"mean_{f}"] = sum(a[f"worst_{f}"] for a in rs) / len(rs)
            row[f"strongest_{f}"] = sum(a["worst_attacker"].startswith(f + "_r") for a in rs)
        methods.append(row)
    return {"agents": agents, "methods": methods}


def strongest_markdown(tables: Mapping[str, list[dict]]) -> str:
    """:func:`strongest_of`'s tables as Markdown (one line per method, then one per agent)."""
    methods, agents = tables["methods"], tables["agents"]
    if not methods:
        return ""
    families = [k[len("mean_"):] for k in methods[0] if k.startswith("mean_")]
    lines = ["| env | condition | method | agents | worst case, mean +- SE (agents) | median agent | "
             + " | ".join(f"{f} only (mean) | strongest {f}" for f in families) + " | attackers' KL |",
             "|---" * (7 + 2 * len(families)) + "|"]
    for m in methods:
        lines.append(f"| {m['env']} | {m['condition']} | {m['algorithm']} | {m['agents']} | {_fmt(m['mean'])} +- "
                     f"{_fmt(m['se_agents'])} | {_fmt(m['median_agent'])} | "
                     + " | ".join(f"{_fmt(m[f'mean_{f}'])} | {m[f'strongest_{f}']}" for f in families)
                     + f" | {_fmt(m['kl_min'], 4)}-{_fmt(m['kl_max'], 4)} |")
    lines += ["", "| method | run | worst | worst attacker | "
              + " | ".join(f"{f} best" for f in families) + " | KL range |",
              "|---" * (5 + len(families)) + "|"]
    for a in agents:
        lines.append(f"| {a['algorithm']} | {a['run']} | {_fmt(a['worst'])} | {a['worst_attacker']} | "
                     + " | ".join(_fmt(a[f"worst_{f}"]) for f in families)
                     + f" | {_fmt(a['kl_min'], 4)}-{_fmt(a['kl_max'], 4)} |")
    return "\n".join(lines) + "\n"
