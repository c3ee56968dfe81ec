"""The examples run and train both players."""

from __future__ import annotations

import runpy
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_minimal_tg_ppo_example_runs():
    main = runpy.run_path(str(ROOT / "examples" / "tg_ppo_minimal.py"))["main"]
    log = main(frames=200, batch=200, beta=0.01)  # one batch: 4 epochs of updates move the adversary
    assert log["kl"] > 0, "the adversary should have moved away from the nominal kernel"
    assert 0 < log["ratio_mean"] < 10


def test_example_cli():
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "tg_ppo_minimal.py"), "--frames", "200", "--batch", "200"],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "ratio_mean" in out.stdout


def test_trainer_example_trains_both_players_without_hydra(tmp_path, capsys):
    """examples/tg_ppo_trainer.py: the Trainer built by hand from TorchRL objects, on Hopper."""
    main = runpy.run_path(str(ROOT / "examples" / "tg_ppo_trainer.py"))["main"]
    trainer = main(env_id="Hopper-v5", frames=512, batch=256, log_dir=str(tmp_path))
    printed = [line.split(None, 1)[1] for line in capsys.readouterr().out.splitlines() if line.startswith("logs: ")]
    assert len(printed) == 1 and Path(printed[0], "scalars").is_dir()  # it says where its logs went
    assert trainer.frames == 512 and trainer.iteration == 2
    assert trainer.metrics["adversary/kl"] > 0  # the adversary moved away from the nominal kernel
    assert trainer.metrics["train/lr"] < 3e-4  # annealed
    logged = {p.name for p in tmp_path.rglob("*.csv")}
    assert {"kl.csv", "episode_return.csv", "return_mean.csv"} <= logged
