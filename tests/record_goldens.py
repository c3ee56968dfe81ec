"""Re-records ``tests/data/golden_metrics.json``: only after a change meant to move the numbers.

    python -m tests.record_goldens                      # every case (about 5 minutes on 2 cores)
    python -m tests.record_goldens active-hopper ...    # some cases (the others are kept)

Each case of ``tests/test_golden.py`` is trained in a fresh process as it is here, then again with
torch's CPU kernels dispatched for AVX2 and for no vector extension (``ATEN_CPU_CAPABILITY``, read
at import; ``MKL_ENABLE_INSTRUCTIONS`` to match) and with ``torch_threads=2``; the seed group's cases
also as a seed group. A metric's spread is its largest difference from the recording over those
runs, and its tolerance ``max(METRIC_RTOL * |value|, SPREAD_FACTOR * spread)`` (the module
docstring of ``tests/test_golden.py`` explains both). Commit the new file with the change that
moved the numbers, and say why in the message.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

#: name -> (environment variables, extra overrides) of the runs that measure the rounding spread
PERTURBATIONS = {
    "avx2 kernels": ({"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}, ()),
    "no-vector kernels": ({"ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}, ()),
    "torch_threads=2": ({}, ("torch_threads=2",)),
}


def _worker(out: str, cases: list[str], extra: list[str], group: bool) -> None:
    from tests import test_golden as g

    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        if group:
            case, seeds = g.SEED_GROUP
            summary = g.train(g.case_config(case, (f"num_seeds={seeds}",)), Path(tmp))
            for golden_case, run in zip(g.SEED_GROUP_CASES, summary["runs"]):
                result[golden_case] = g.logged_metrics(Path(run["output_dir"]))
        for i, case in enumerate(cases):
            run_dir = Path(tmp) / str(i)
            g.train(g.case_config(case, tuple(extra)), run_dir)
            result[case] = g.logged_metrics(run_dir)
    Path(out).write_text(json.dumps(result))


def _spawn(cases: list[str], env: dict[str, str], extra: tuple[str, ...] = (), group: bool = False) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        cmd = [sys.executable, "-m", "tests.record_goldens", "--worker", f.name, *cases]
        cmd += [f"--extra={e}" for e in extra] + (["--group"] if group else [])
        subprocess.run(cmd, check=True, env={**os.environ, **env}, cwd=Path(__file__).resolve().parents[1])
        return json.loads(Path(f.name).read_text())


def record(cases: list[str] | None = None) -> dict:
    """Trains ``cases`` (default: all) as described above and updates the golden file; returns it."""
    from tests import test_golden as g

    all_cases = [*g.CASES, *g.METRIC_CASES]
    cases = cases or all_cases
    unknown = sorted(set(cases) - set(all_cases))
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; the cases are {all_cases}")
    here = _spawn(cases, {})
    runs = {name: _spawn(cases, env, extra) for name, (env, extra) in PERTURBATIONS.items()}
    if any(c in g.SEED_GROUP_CASES for c in cases):
        runs["seed group"] = _spawn([], {}, group=True)
    previous = g.load_metric_goldens()
    goldens = {c: previous[c] for c in all_cases if c in previous and c not in cases}
    for case in cases:
        golden = {}
        for name, values in here[case].items():
            batches = []
            for i, value in enumerate(values):
                spread = max(abs(run[case][name][i] - value) for run in runs.values() if case in run)
                tol = max(g.METRIC_RTOL * abs(value), g.SPREAD_FACTOR * spread, 1e-12)
                batches.append([value, tol, spread])
            golden[name] = batches
        goldens[case] = golden
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parent).stdout.strip() or None
    doc = {
        "_about": ("logged metrics of two tiny batches per case of tests/test_golden.py: metric -> "
                   "[[value, tolerance, measured rounding spread] per batch]; written by "
                   "`python -m tests.record_goldens` (see its docstring for how the spread is measured)"),
        "recorded_on": g.numerics_signature(),
        "commit": commit,
        "spread_from": sorted(runs),
        "cases": {c: goldens[c] for c in all_cases if c in goldens},
    }
    g.METRICS_PATH.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", help="cases to re-record (default: all)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--extra", action="append", default=[], help=argparse.SUPPRESS)
    parser.add_argument("--group", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        _worker(args.worker, args.cases, args.extra, args.group)
    else:
        doc = record(args.cases)
        for case, golden in doc["cases"].items():
            rel = max(b[2] / max(abs(b[0]), 1e-300) for batches in golden.values() for b in batches)
            print(f"{case}: {len(golden)} metrics, largest spread {rel:.2g} relative")


if __name__ == "__main__":
    main()
