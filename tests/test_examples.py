"""The hand-written TorchRL example runs and trains both players."""

from __future__ import annotations

import runpy
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_minimal_tg_ppo_example_runs():
    main = runpy.run_path(str(ROOT / "examples" / "tg_ppo_minimal.py"))["main"]
    log = main(frames=400, batch=200, beta=0.01)
    assert log["kl"] > 0, "the adversary should have moved away from the nominal kernel"
    assert 0 < log["ratio_mean"] < 10


def test_example_cli():
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "tg_ppo_minimal.py"), "--frames", "200", "--batch", "200"],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ratio_mean" in out.stdout
