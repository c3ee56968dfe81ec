"""Collect finished training runs into a table and a learning-curve figure.

Library use (returns data; writes files only when ``out`` is given)::

    from torchrl_tg.evaluation.summarize import summarize_runs
    report = summarize_runs(["outputs/run_a", "outputs/run_b"])
    report["rows"]     # one dict per finished run
    report["summary"]  # {env: {label: {"final_return_mean", "sem_over_seeds", "seeds", "per_seed"}}}
    report["warnings"] # labels covering several experiments, groups the figure cannot draw

Command line (the same function, writing ``runs.csv``, ``summary.json`` and ``curves.png`` into
``--out``)::

    torchrl-tg-summarize RUN_DIR [RUN_DIR ...] --out DIR
    python -m torchrl_tg.evaluation.summarize RUN_DIR [RUN_DIR ...] --out DIR

Reads each run's ``summary.json`` (final deterministic evaluation, the run's config) and its CSV
logs (``eval/return_mean`` over frames). Directories without ``summary.json`` (unfinished runs)
are skipped. Runs are labelled by their experiment, as the evaluation labels them
(:func:`torchrl_tg.evaluation.experiments.experiment_labels`: :func:`torchrl_tg.evaluation.runs.run_label`,
and what differs where one such label covers several experiments, e.g. two KL budgets), so seeds
of different experiments are never pooled; the summary's standard error over seeds comes from
:func:`torchrl_tg.stats.sample_stats`.

Unlike ``torchrl-tg-evaluate`` (:mod:`torchrl_tg.evaluation.cli`), nothing is evaluated again: this reads
what training wrote (its final evaluation), in seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_tg.evaluation.aggregate import write_csv
from torchrl_tg.evaluation.experiments import experiment_labels
from torchrl_tg.evaluation.figures import (
    draw_curves,
    frames_formatter,
    pyplot,
    run_curve,
    save_figure,
)
from torchrl_tg.evaluation.runs import run_label
from torchrl_tg.run_folder import RunFolder
from torchrl_tg.stats import sample_stats


def collect(run_dirs: Sequence[str | Path]) -> tuple[list[dict[str, Any]], list[str]]:
    """One row per finished run (``summary.json`` present): identity and final evaluation.

    Returns:
        ``(rows, warnings)``: each row's ``label`` is its experiment's
        (:func:`~torchrl_tg.evaluation.experiments.experiment_labels`: the method's name, and what
        differs where that name covers several experiments in one env), with one warning per such
        name.
    """
    rows, configs = [], []
    for r in run_dirs:
        run = Path(r)
        summary_path = RunFolder(run).summary
        if not summary_path.is_file():
            continue
        try:
            s = json.loads(summary_path.read_text())
            cfg = s["config"]
            ev = s["final_eval"]
            env_id, seed, frames = cfg["env"]["id"], cfg["seed"], s["frames"]
        except (ValueError, KeyError, TypeError) as err:
            raise ValueError(f"run {str(run)!r}: {str(summary_path)!r} is not a training summary "
                             f"(missing or unreadable {err})") from err
        rows.append({
            "run": str(run), "env": env_id, "label": run_label(cfg), "seed": seed,
            "frames": frames, "final_return_mean": ev.get("return_mean"),
            "final_return_sem": ev.get("return_sem"), "final_episodes": ev.get("episodes"),
            "train_return_last100": s.get("train_return_last100"),
        })
        configs.append(cfg)
    labels, warnings = experiment_labels([(r["run"], cfg, r["frames"]) for r, cfg in zip(rows, configs)])
    for r, label in zip(rows, labels):
        r["label"] = label
    return rows, warnings


def group_final_returns(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean and standard error over seeds of the final evaluation return, per env and label.

    Returns:
        ``{env: {label: {"final_return_mean", "sem_over_seeds", "seeds", "per_seed"}}}``;
        ``sem_over_seeds`` is ``nan`` for a single seed.

    Examples:
        >>> from torchrl_tg.evaluation.summarize import group_final_returns
        >>> rows = [{"env": "E", "label": "tg_ppo", "final_return_mean": r} for r in (1.0, 2.0, 3.0, 4.0)]
        >>> g = group_final_returns(rows)["E"]["tg_ppo"]
        >>> g["final_return_mean"], round(g["sem_over_seeds"], 6), g["seeds"], g["per_seed"]
        (2.5, 0.645497, 4, [1.0, 2.0, 3.0, 4.0])
    """
    groups: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["label"])].append(r["final_return_mean"])
    summary: dict[str, Any] = {}
    for (env, label), vals in sorted(groups.items()):
        s = sample_stats(vals)
        summary.setdefault(env, {})[label] = {"final_return_mean": s.mean, "sem_over_seeds": s.sem,
                                              "seeds": s.n, "per_seed": vals}
    return summary


def summarize_runs(run_dirs: Sequence[str | Path], *, out: str | Path | None = None) -> dict[str, Any]:
    """Collects finished runs and groups their final returns over seeds.

    Args:
        run_dirs: training run directories; those without ``summary.json`` are skipped.

    Keyword Args:
        out: if given, a folder (created) that receives ``runs.csv`` (the rows), ``summary.json``
            (the grouped summary) and ``curves.png`` (evaluation return over frames per run).

    Returns:
        ``{"rows": [...], "summary": {...}, "warnings": [...]}``: :func:`collect`'s rows and
        :func:`group_final_returns`' summary, exactly what the files hold, and one line per label
        covering several experiments and per label the figure cannot draw (no run of it logged a curve).

    Raises:
        ValueError: none of ``run_dirs`` is a finished run, or a ``summary.json`` is malformed.
    """
    rows, warnings = collect(run_dirs)
    if not rows:
        raise ValueError("no finished run (summary.json) among the given directories")
    summary = group_final_returns(rows)
    if out is not None:
        warnings += write_report(rows, summary, out)
    return {"rows": rows, "summary": summary, "warnings": warnings}


def write_report(rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], out: str | Path) -> list[str]:
    """Writes ``runs.csv``, ``summary.json`` and ``curves.png`` into ``out`` (created); returns
    :func:`plot_curves`' warnings."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "runs.csv", rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return plot_curves(rows, out / "curves.png")


def plot_curves(rows: Sequence[Mapping[str, Any]], path: Path) -> list[str]:
    """One panel per env: per label, the evaluation return over frames of its runs
    (:func:`~torchrl_tg.evaluation.figures.draw_curves`: the mean across seeds with a +-1
    standard-error band, or each run where they share no frames), frames labelled in k/M.

    Returns:
        One line per (env, label) with no curve to draw (none of its runs logged
        ``eval/return_mean``).
    """
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 3.8), squeeze=False)
    warnings = []
    for ax, env in zip(axes[0], envs):
        by_label: dict[str, list[dict[int, float]]] = defaultdict(list)
        for r in rows:
            if r["env"] == env:
                by_label[r["label"]].append(dict(run_curve(r["run"])))
        for label, curves in sorted(by_label.items()):
            drawn = [c for c in curves if c]
            if drawn:
                draw_curves(ax, label, drawn)
            else:
                warnings.append(f"{path.name}: {env}, {label!r} not drawn: none of its {len(curves)} run(s) "
                                "logged eval/return_mean")
        ax.xaxis.set_major_formatter(frames_formatter)
        ax.xaxis.set_major_locator(MaxNLocator(6))
        ax.set_title(f"{env}: mean across seeds, band +-1 SE")
        ax.set_xlabel("training frames")
        ax.set_ylabel("eval return (deterministic)")
        ax.legend(fontsize=8)
    save_figure(fig, path)
    return warnings


def main(argv: Sequence[str] | None = None) -> int:
    """``torchrl-tg-summarize``: parses the arguments and calls :func:`summarize_runs`."""
    p = argparse.ArgumentParser(prog="torchrl-tg-summarize", description="Summarise training runs.")
    p.add_argument("runs", nargs="+", help="training run directories (with summary.json)")
    p.add_argument("--out", required=True, help="output folder (created)")
    a = p.parse_args(argv)
    try:
        report = summarize_runs(a.runs, out=a.out)
    except ValueError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    for line in report["warnings"]:
        print(f"warning: {line}", file=sys.stderr)
    print(json.dumps(report["summary"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
