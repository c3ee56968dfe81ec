"""Do two checkouts train the campaign's groups to the same bits? (PLAN.md change log, 2026-12-20)

The campaign's training runs from a fixed checkout (``/work/campaign``). Before it moves to a newer
one (faster, and meant to change no bit), this trains every method of ``campaign.METHODS`` as a tiny
seed group with each checkout and compares the final checkpoints tensor by tensor: weights,
optimiser states, RNG states, the collector's state and the logged extras. It also continues a
group the old checkout wrote with each checkout (``resume=``, ``extend_budget=true``), which is what
the campaign does with a group it had started, and compares those. Exits 1 on any difference.

Usage::

    python docs/results/mujoco/check_code_update.py OLD_CHECKOUT NEW_CHECKOUT [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import METHODS  # noqa: E402

#: a tiny group: 2 seeds x 2 batches of 2,048 frames, then continued to 3 batches
TINY = ["num_seeds=2", "seed=0", "collector.total_frames=4096", "checkpoint_interval=2048", "eval.interval=100000",
        "eval.episodes=1", "logger=csv", "logger.progress_bar=false"]
MORE = ["collector.total_frames=6144", "extend_budget=true"]


def train(checkout: Path, env: str, method: str, out: Path, extra: list[str] = ()) -> None:
    cmd = [sys.executable, str(checkout / "train.py"), f"env={env}", *METHODS[method], *TINY, *extra,
           f"hydra.run.dir={out}"]
    # PYTHONPATH: the checkout's package, not the editable install's
    proc = subprocess.run(cmd, cwd=checkout, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(checkout)})
    if proc.returncode:
        raise SystemExit(f"{method} in {checkout} failed:\n{proc.stderr[-2000:]}")


def differences(a, b, path: str = "") -> list[str]:
    """Every leaf where two checkpoint trees differ (tensors and arrays bit for bit)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in differences(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    if torch.is_tensor(a) and torch.is_tensor(b):
        same = a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
        return [] if same else [f"{path}: tensors differ"]
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return [] if a.dtype == b.dtype and np.array_equal(a, b) else [f"{path}: arrays differ"]
    return [] if type(a) is type(b) and a == b else [f"{path}: {a!r} != {b!r}"]


def compare(left: Path, right: Path) -> list[str]:
    found = []
    for ckpt in sorted(left.glob("s*/checkpoints/last.pt")):
        other = right / ckpt.relative_to(left)
        a, b = (torch.load(p, weights_only=False, map_location="cpu") for p in (ckpt, other))
        a.pop("config"), b.pop("config")  # holds the run's own paths
        found += [f"{ckpt.relative_to(left)}{d}" for d in differences(a, b)]
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--methods", nargs="*", default=list(METHODS))
    parser.add_argument("--env", default="hopper_v4", help="a conf/env option (default hopper_v4)")
    args = parser.parse_args()
    work = args.out or Path(tempfile.mkdtemp(prefix="code_update_"))
    failed = False
    for method in args.methods:
        runs = {name: work / args.env / method / name for name in ("old", "new", "old_more", "new_more")}
        train(args.old, args.env, method, runs["old"])
        train(args.new, args.env, method, runs["new"])
        for who in ("old", "new"):  # both continue the old checkout's group
            shutil.copytree(runs["old"], runs[f"{who}_more"])
            checkout = args.old if who == "old" else args.new
            train(checkout, args.env, method, runs[f"{who}_more"], [*MORE, f"resume={runs[f'{who}_more']}"])
        fresh, resumed = compare(runs["old"], runs["new"]), compare(runs["old_more"], runs["new_more"])
        if not compare(runs["old"], runs["old_more"]):  # the comparison must see one more batch
            raise SystemExit(f"{method}: 2 and 3 batches compare equal: the comparison checks nothing")
        verdict = "same bits" if not (fresh or resumed) else "DIFFERENT"
        print(f"{args.env} {method}: fresh 2 batches {len(fresh)} differences, continued to 3: {len(resumed)} -> {verdict}",
              flush=True)
        for d in (fresh + resumed)[:10]:
            print("   ", d)
        failed |= bool(fresh or resumed)
    return int(failed)


if __name__ == "__main__":
    raise SystemExit(main())
