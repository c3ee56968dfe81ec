"""``python -m torchrl_tg.evaluation.prune RUN_OR_MULTIRUN ... [--threshold 500]``: keep only the
checkpoints the thesis's CartPole rule can still select (:func:`~torchrl_tg.evaluation.runs.prune_history`).

Safe during training and before evaluation: the rule's pick over the pruned history equals its pick
over the full one, now and after more checkpoints are added (``tests/test_evaluation.py``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from torchrl_tg.evaluation.runs import RunError, discover_runs, prune_history


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m torchrl_tg.evaluation.prune", description=__doc__.split("\n")[0])
    p.add_argument("paths", nargs="+", help="run folders or multirun / seed-group folders")
    p.add_argument("--threshold", type=float, default=500.0, help="the rule's threshold (default 500)")
    a = p.parse_args(argv)
    try:
        runs = discover_runs(a.paths)
    except RunError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    removed = 0
    for run in runs:
        try:
            removed += len(prune_history(run, a.threshold))
        except RunError as err:
            print(f"run {str(run)!r} not pruned: {err}", file=sys.stderr)
    print(f"{len(runs)} runs, {removed} checkpoints removed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
