"""End-to-end training speed of this checkout against an earlier commit, side by side in one run.

For a refactor that must not change speed (nor numbers: ``tests/test_golden.py``): the earlier
commit is checked out into a temporary ``git worktree``, and both versions train the same configs in
fresh subprocesses, interleaved (old, new, old, new, ...), each timed differentially
(``t(1 + K batches) - t(1 batch)``, so start-up and the first evaluation cancel). The old version is
run through its ``train.run`` (before the trainer redesign) or ``torchrl_tg.training.job.run``.

    python benchmarks/refactor_parity.py --ref cc8a18b --env hopper --algos ppo,tg_ppo --reps 3

Prints frames/s per version and the ratio new/old (median over repetitions) as Markdown, and writes
JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs one training in a subprocess whose sys.path starts at the version's checkout.
_CHILD = r"""
import sys, tempfile, time, warnings, contextlib, io
root, overrides = sys.argv[1], sys.argv[2:]
sys.path.insert(0, root)
warnings.filterwarnings("ignore")
from hydra import compose, initialize_config_dir
from torchrl_tg.training.config import register_configs
try:
    from torchrl_tg.training.job import run
except ImportError:  # before the trainer redesign
    from train import run
register_configs()
with initialize_config_dir(config_dir=root + "/conf", version_base="1.3"):
    cfg = compose(config_name="config", overrides=overrides)
with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
    start = time.perf_counter()
    run(cfg, tmp)
    print(time.perf_counter() - start)
"""


def _seconds(root: Path, env: str, algo: str, batches: int) -> float:
    overrides = [
        f"env={env}", f"algo={algo}", f"collector.total_frames={2048 * batches}", "logger=none",
        "logger.progress_bar=false", "eval.episodes=1", "eval.max_steps=10", "eval.interval=100000000",
        "checkpoint_interval=100000000",
    ]
    out = subprocess.run([sys.executable, "-c", _CHILD, str(root), *overrides], capture_output=True,
                         text=True, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return float(out.stdout.strip().splitlines()[-1])


def fps(root: Path, env: str, algo: str, batches: int) -> float:
    """Training frames/s, differential over ``batches`` batches of 2,048 frames."""
    t1 = _seconds(root, env, algo, 1)
    tk = _seconds(root, env, algo, 1 + batches)
    return 2048 * batches / max(tk - t1, 1e-9)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", required=True, help="the earlier commit (e.g. the one before a refactor)")
    p.add_argument("--env", default="hopper")
    p.add_argument("--algos", default="ppo,tg_ppo")
    p.add_argument("--batches", type=int, default=3)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--out", default=None, help="JSON output path")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), a.ref],
                       check=True, capture_output=True)
        try:
            samples: dict[str, dict[str, list[float]]] = {}
            for _ in range(a.reps):
                for algo in a.algos.split(","):
                    for version, root in (("old", old), ("new", ROOT)):
                        samples.setdefault(algo, {}).setdefault(version, []).append(
                            fps(root, a.env, algo, a.batches))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=False)
    result = {"ref": a.ref, "env": a.env, "batches": a.batches, "reps": a.reps, "samples": samples}
    print(f"| {a.env} | old ({a.ref}) frames/s | new frames/s | new / old |")
    print("|---|---|---|---|")
    for algo, s in samples.items():
        o, n = statistics.median(s["old"]), statistics.median(s["new"])
        result.setdefault("median", {})[algo] = {"old": o, "new": n, "ratio": n / o}
        print(f"| {algo} | {o:.0f} | {n:.0f} | {n / o:.3f} |")
    if a.out:
        Path(a.out).write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
