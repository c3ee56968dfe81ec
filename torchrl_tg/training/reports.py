"""The files of the training reports: a CSV of rows, a JSON summary and a matplotlib figure.

:func:`~torchrl_tg.training.robustness.evaluate_robustness` and
:func:`~torchrl_tg.training.summarize.summarize_runs` write their reports through these helpers,
so the CSV layout, the JSON formatting and the figure backend exist once.

Examples:
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> from torchrl_tg.training.reports import write_tables
    >>> out = write_tables(Path(tempfile.mkdtemp()) / "report", [{"run": "a", "return": 1.5}],
    ...                    {"a": 1.5}, rows_name="runs.csv", summary_name="summary.json")
    >>> (out / "runs.csv").read_text().splitlines()
    ['run,return', 'a,1.5']
    >>> json.loads((out / "summary.json").read_text())
    {'a': 1.5}
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["pyplot", "save_figure", "write_tables"]


def write_tables(
    out: str | Path,
    rows: Sequence[Mapping[str, Any]],
    summary: Mapping[str, Any],
    *,
    rows_name: str,
    summary_name: str,
) -> Path:
    """Writes ``rows`` as CSV (columns: the first row's keys) and ``summary`` as indented JSON.

    Returns:
        The folder ``out`` (created).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / rows_name, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / summary_name).write_text(json.dumps(summary, indent=2))
    return out


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive ``Agg`` backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, *, dpi: int = 120) -> None:
    """Lays out ``fig``, saves it to ``path`` and closes it."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
