"""Per-module counts of the last ``mutmut run`` (``make mutation``), joined with the triage list.

Reads ``mutants/<path>.meta`` (mutmut 3's per-file results) for every file that ``[tool.mutmut]``
``only_mutate`` lists in ``pyproject.toml``, and ``docs/results/mutation/equivalent.csv`` (the
surviving mutants judged equivalent, one line of reason each). Writes ``counts.json`` and
``counts.csv`` beside this script, prints a Markdown table, and lists every surviving mutant that
the triage list does not explain (exit status 1 when there is one, so a new survivor is noticed).

Run from the repository root: ``.venv/bin/python docs/results/mutation/summarize.py [ROOT ...]``
(several roots: per module, the one whose ``mutants/`` holds the most verdicts).
"""

from __future__ import annotations

import csv
import json
import sys

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]

#: mutmut 3.10's exit codes (mutmut/stats.py), grouped the way the report counts them
KILLED = {1, 3}
TIMEOUT = {-24, 24, 36, 152, 255}
SURVIVED = {0}
NO_TESTS = {5, 33}
NOT_CHECKED = {None}


def _status(code) -> str:
    if code in KILLED:
        return "killed"
    if code in TIMEOUT:
        return "timeout"
    if code in SURVIVED:
        return "survived"
    if code in NO_TESTS:
        return "no_tests"
    if code in NOT_CHECKED:
        return "not_checked"
    return "suspicious"


def load_triage(path: Path = HERE / "equivalent.csv") -> dict[str, tuple[str, str]]:
    """``{mutant: (kind, reason)}``.

    kind is ``equivalent`` (no test can tell it apart; left out of the score), ``message`` (changes
    only an error message's text; counted as not detected) or ``killed_later`` (killed when checked
    by hand: the mutant's diff, ``mutmut show NAME``, applied to a clean copy of the same code and the
    module's subset tests run, including tests written after the recorded run; counted as detected).
    """
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["mutant"] and not r["mutant"].startswith("#")]
    return {r["mutant"]: (r["kind"], r["reason"]) for r in rows}


def _checked(meta: Path) -> int:
    if not meta.exists():
        return 0
    return sum(c is not None for c in json.loads(meta.read_text())["exit_code_by_key"].values())


def summarize(root: Path = ROOT, *more: Path) -> tuple[list[dict], list[str]]:
    """Per-module counts; with several roots, each module's counts come from the root whose
    ``mutants/`` holds the most verdicts for it (runs split over checkouts, README)."""
    # the configuration (the files to report) is this checkout's, as is the triage list
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
    mutants_dirs = [r / conf.get("mutants_dir", "mutants") for r in (root, *more)]
    triage = load_triage()
    rows, unexplained = [], []
    for rel in conf["only_mutate"]:
        meta = max((d / (rel + ".meta") for d in mutants_dirs), key=_checked)
        counts = dict(module=rel.removeprefix("torchrl_tg/"), mutants=0, killed=0, timeout=0,
                      survived=0, timeout_0s=0, killed_later=0, equivalent=0, message=0, no_tests=0, not_checked=0, suspicious=0)
        if meta.exists():
            data = json.loads(meta.read_text())
            for name, code in data["exit_code_by_key"].items():
                status = _status(code)
                if status == "timeout" and not data.get("durations_by_key", {}).get(name):
                    status = "timeout_0s"  # not a real timeout (README): not counted as detected
                counts["mutants"] += 1
                # a triage line also overrides a timeout: mutmut 3.10 reported some mutants of
                # envs/noise.py as timeouts after 0 s (README), so those were checked by hand
                if status in ("survived", "timeout", "timeout_0s") and name in triage:
                    counts[triage[name][0]] += 1
                    continue
                counts[status] += 1
                if status in ("survived", "timeout_0s", "no_tests", "suspicious"):
                    unexplained.append(f"{name}: {status}")
        detected = counts["killed"] + counts["timeout"] + counts["killed_later"]
        # the score leaves out the equivalent mutants (no test can tell them apart) and counts the
        # message-only ones as not detected
        scored = counts["mutants"] - counts["equivalent"] - counts["not_checked"]
        counts["score"] = round(100.0 * detected / scored, 1) if scored else None
        rows.append(counts)
    return rows, unexplained


def write(rows: list[dict]) -> None:
    (HERE / "counts.json").write_text(json.dumps(rows, indent=1) + "\n")
    with (HERE / "counts.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def markdown(rows: list[dict]) -> str:
    cols = ["module", "mutants", "killed", "timeout", "killed_later", "survived", "timeout_0s",
            "equivalent", "message", "no_tests",
            "not_checked", "score"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join("" if r[c] is None else str(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # optional: the roots of other checkouts whose mutants/ to read (the triage list stays this
    # one); per module, the root with the most verdicts is used
    roots = [Path(a).resolve() for a in argv] or [ROOT]
    rows, unexplained = summarize(*roots)
    write(rows)
    print(markdown(rows))
    for line in unexplained:
        print("unexplained:", line)
    return 1 if unexplained else 0


if __name__ == "__main__":
    sys.exit(main())
