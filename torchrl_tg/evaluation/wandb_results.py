"""Evaluation results into the training runs' wandb runs (``torchrl-tg-evaluate --wandb``).

A run trained with ``logger=wandb`` leaves ``wandb_run.json`` in its folder
(:func:`~torchrl_tg.training.factories.make_logger`: id, project, group, job type). For each
evaluated run that has one, :func:`attach_results` resumes that wandb run by its id
(``wandb.init(id=..., resume="allow")``, offline: no network, no key, no prompt) and writes

- summary metrics ``robustness/<condition>/return_mean``, ``.../return_se`` (across the run's
  episodes), ``.../episodes`` and, for the attacker, ``.../kl_reached``;
- an artifact ``robustness-<id>`` (type ``evaluation``) holding the table of those per-condition
  numbers (``conditions``) and the run's rows of ``episodes.csv`` (``episodes``). Artifacts, unlike
  ``run.log``, carry no step, so they sync after the training's history whatever its last step.

and, per wandb group among them (a sweep), one run of ``job_type="evaluation"`` in that group with
the group's aggregate table (``summary.csv``: both standard errors, IQM and CIs) as an artifact.

The offline runs are written under ``<out>/wandb/``; ``wandb sync <run dir>/wandb/offline-run-*
<out>/wandb/offline-run-*`` uploads training and evaluation into the same runs (``wandb sync``
syncs the files of one run in order of start time). A run without ``wandb_run.json`` (trained with
the CSV logger) gets one line in the returned ``problems``; its results stay in the CSV.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import struct
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_tg.run_folder import WANDB_RUN_FILE, RunFolder
from torchrl_tg.stats import sample_stats
from torchrl_tg.training.factories import read_wandb_run

CONDITION_TABLE_COLUMNS = ("condition", "kind", "noise", "std", "mass_scale", "friction_scale", "kl_radius",
                           "kl_reached", "episodes", "return_mean", "return_se", "return_min", "return_max")


def wandb_records(path: str | Path) -> list[Any]:
    """The protobuf ``Record`` messages of a local wandb run file (``run-<id>.wandb``).

    The file is a LevelDB-style log: a 7-byte header (``:W&B``, magic, version), then 32 KiB
    blocks of chunks, each ``crc32 (4 bytes), length (2), type (1)`` and its data; a record is one
    FULL chunk or FIRST, MIDDLE..., LAST; a block's tail shorter than a chunk header is padding.
    """
    from wandb.proto import wandb_internal_pb2 as pb

    data = Path(path).read_bytes()
    if data[:4] != b":W&B":
        raise ValueError(f"{str(path)!r} is not a wandb run file")
    out, pos, buf, block = [], 7, b"", 32768
    while pos + 7 <= len(data):
        if block - pos % block < 7:
            pos += block - pos % block
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        pos += 7
        if kind == 0 and length == 0:  # zero padding: the end of what was written
            break
        buf += data[pos:pos + length]
        pos += length
        if kind in (1, 4):  # FULL, or the LAST chunk of a record
            rec = pb.Record()
            rec.ParseFromString(buf)
            out.append(rec)
            buf = b""
    return out


def wandb_history(run_dir: str | Path, key: str, step_key: str) -> list[tuple[int, float]]:
    """``(step, value)`` of metric ``key`` (steps from ``step_key``) in a run folder's local wandb
    files (``wandb/offline-run-*`` and ``wandb/run-*``; a resumed run's files merged by step, the
    later file winning). Empty without wandb files, or without wandb installed."""
    files = sorted(Path(run_dir).glob("wandb/*run-*/run-*.wandb"), key=lambda f: f.parent.name.split("run-", 1)[1])
    points: dict[int, float] = {}
    for f in files:
        try:
            records = wandb_records(f)
        except (ImportError, ValueError, OSError):
            return []
        for r in records:
            if r.WhichOneof("record_type") != "history":
                continue
            items = {(i.key or "/".join(i.nested_key)): i.value_json for i in r.history.item}
            if key in items and step_key in items:
                try:
                    points[int(float(json.loads(items[step_key])))] = float(json.loads(items[key]))
                except (TypeError, ValueError):
                    continue
    return sorted(points.items())


def run_folder(run: str | Path) -> Path:
    """The run folder of an ``episodes.csv`` ``run`` value (a folder, or a checkpoint file in it)."""
    p = Path(run)
    if p.is_file() or p.suffix == ".pt":
        return RunFolder.of_checkpoint(p).path
    return p


def condition_table(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per condition of one run's rows: episodes, mean, standard error, min and max of the return.

    Examples:
        >>> t = condition_table([{"condition": "c", "kind": "noise", "return": "1"},
        ...                      {"condition": "c", "kind": "noise", "return": "3"}])
        >>> t[0]["episodes"], t[0]["return_mean"], round(t[0]["return_se"], 6)
        (2, 2.0, 1.0)
    """
    by_cond: dict[str, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        by_cond[r["condition"]].append(r)
    table = []
    for cond, rs in by_cond.items():
        returns = [float(r["return"]) for r in rs]
        s = sample_stats(returns)
        first = rs[0]
        kl = first.get("kl_reached", "")
        table.append({
            "condition": cond, **{c: first.get(c, "") for c in CONDITION_TABLE_COLUMNS[1:7]},
            "kl_reached": float(kl) if kl not in ("", None) else "", "episodes": s.n,
            "return_mean": s.mean, "return_se": s.sem, "return_min": min(returns), "return_max": max(returns),
        })
    return table


def _csv_text(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _cells(row: Mapping[str, Any], columns: Sequence[str]) -> list[Any]:
    """A table row, missing values (``""``) as ``None`` so that every column keeps one type."""
    return [None if row.get(c, "") == "" else row[c] for c in columns]


def _quiet_offline_env(mode: str) -> None:
    os.environ["WANDB_MODE"] = mode
    os.environ.setdefault("WANDB_SILENT", "true")
    os.environ.setdefault("WANDB_DISABLE_CODE", "true")


def _finite(x: float) -> float | None:
    return x if isinstance(x, float) and math.isfinite(x) else None


def attach_results(rows: Sequence[Mapping[str, Any]], *, out: str | Path, tables: Mapping[str, list] | None = None,
                   mode: str = "offline", reps: int = 2000) -> dict[str, Any]:
    """Writes each run's evaluation results into its training wandb run (see the module's docstring).

    Args:
        rows: ``episodes.csv`` rows (:func:`~torchrl_tg.evaluation.evaluate.evaluate`'s ``rows``).

    Keyword Args:
        out: the evaluation's output folder; the offline runs go to ``<out>/wandb/``.
        tables: :func:`~torchrl_tg.evaluation.aggregate.aggregate`'s tables of ``rows``: their
            ``summary`` goes into the group's ``evaluation`` run when all rows are one group's; with
            several groups each gets the statistics of its own rows (omitted: no group runs).
        mode: ``offline`` (default: no network, never a prompt) or ``online``.
        reps: bootstrap replications of a group's own statistics.

    Returns:
        ``{"attached": [{"run", "id", "group", "dir"}], "groups": [{"group", "id", "dir"}],
        "problems": [one line per run without a wandb run]}``.
    """
    if mode not in ("offline", "online"):
        raise ValueError(f"mode: 'offline' or 'online', got {mode!r}")
    import wandb

    _quiet_offline_env(mode)
    out = Path(out)
    (out / "wandb").mkdir(parents=True, exist_ok=True)
    by_run: dict[Path, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        by_run[run_folder(r["run"])].append(r)
    attached, problems = [], []
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = defaultdict(list)  # (project, group) -> rows
    for folder, rs in by_run.items():
        info = read_wandb_run(folder)
        if info is None:
            problems.append(f"run {str(folder)!r}: no {WANDB_RUN_FILE} (not trained with logger=wandb); "
                            "results not attached to wandb")
            continue
        run = wandb.init(id=info["id"], project=info.get("project"), group=info.get("group"),
                         job_type=info.get("job_type") or "train", name=info.get("name"), dir=str(out),
                         resume="allow", mode=mode, reinit="create_new")
        try:
            table = condition_table(rs)
            for t in table:
                key = f"robustness/{t['condition']}"
                run.summary[f"{key}/return_mean"] = t["return_mean"]
                run.summary[f"{key}/return_se"] = _finite(t["return_se"])
                run.summary[f"{key}/episodes"] = t["episodes"]
                if t["kl_reached"] != "":
                    run.summary[f"{key}/kl_reached"] = t["kl_reached"]
            art = wandb.Artifact(f"robustness-{info['id']}", type="evaluation",
                                 metadata={"selection": rs[0].get("selection", ""), "rows": len(rs)})
            art.add(wandb.Table(columns=list(CONDITION_TABLE_COLUMNS),
                                data=[_cells(t, CONDITION_TABLE_COLUMNS) for t in table]), "conditions")
            with art.new_file("episodes.csv", mode="w") as f:
                f.write(_csv_text(rs, list(rs[0].keys())))
            run.log_artifact(art)
            attached.append({"run": str(folder), "id": run.id, "group": info.get("group"),
                             "dir": str(Path(run.dir).parent)})
        finally:
            run.finish()
        if info.get("group"):
            groups[(info.get("project"), info["group"])].extend(rs)
    group_runs = []
    for (project, group), group_rows in groups.items() if tables is not None else ():
        if len(groups) == 1 and len(group_rows) == len(rows):
            summary = list(tables.get("summary", []))  # the group is the whole evaluation
        else:  # several groups (or runs outside any): each group's own statistics
            from torchrl_tg.evaluation.aggregate import aggregate

            summary = aggregate(group_rows, reps=reps)["summary"]
        if not summary:
            continue
        run = wandb.init(project=project, group=group, job_type="evaluation", name=f"evaluation_{Path(group).name}",
                         dir=str(out), mode=mode, reinit="create_new")
        try:
            columns = list(summary[0].keys())
            art = wandb.Artifact(f"robustness-summary-{run.id}", type="evaluation")
            art.add(wandb.Table(columns=columns, data=[_cells(s, columns) for s in summary]), "summary")
            run.log_artifact(art)
            group_runs.append({"group": group, "id": run.id, "dir": str(Path(run.dir).parent)})
        finally:
            run.finish()
    return {"attached": attached, "groups": group_runs, "problems": problems}
