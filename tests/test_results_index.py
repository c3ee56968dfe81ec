"""docs/results/README.md: the index lists every result folder and file, and nothing that is gone.

A result nobody can find from the index is as good as lost (an earlier index lacked CartPole and
listed one folder twice with a stale status).
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
# a row's first cell: one or more backticked names, e.g. | `throughput.md`, `throughput.json` |
ROW = re.compile(r"^\| (?P<cell>`[^|]+`) \|", re.M)


def _listed(text: str) -> list[str]:
    names = []
    for m in ROW.finditer(text):
        names += [n.rstrip("/") for n in re.findall(r"`([^`]+)`", m["cell"])]
    return names


def test_every_result_is_listed_once_and_every_listed_one_exists():
    listed = _listed((RESULTS / "README.md").read_text())
    present = sorted(p.name for p in RESULTS.iterdir()
                     if p.name != "README.md" and not p.name.startswith((".", "__")))
    assert sorted(set(listed)) == present, (
        f"docs/results/README.md lists {sorted(set(listed) - set(present))} that are gone and "
        f"misses {sorted(set(present) - set(listed))}")
    assert len(listed) == len(set(listed)), f"listed twice: {sorted({n for n in listed if listed.count(n) > 1})}"


def test_the_row_pattern_reads_a_cell_of_several_names():
    text = "| folder | what |\n|---|---|\n| `a.md`, `a.json` | x |\n| `b/` | y |\n"
    assert _listed(text) == ["a.md", "a.json", "b"]
