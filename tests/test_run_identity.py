"""A run folder is the run's identity (issue 26, items 1, 2 and 4).

Killed runs (SIGKILL: no handler, no marker) continue from their folder's checkpoint when the same
command runs again, with logs that hold each row once and with the parameters and the final
evaluation of an uninterrupted run; a finished run trains nothing; ``resume=<dir>`` runs in
``<dir>`` and does not restore the old ``stop_after_frames``; a budget grows only when asked to, and
the extension is recorded; failed commands leave no folder; names tell runs apart.

Tiny CartPole runs (64-frame batches); the killed process is ``train.py`` itself, the reruns and
the uninterrupted references run in this process (``job.run``, what ``train.py`` calls).
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_tg.run_folder import RunFolder
from torchrl_tg.training.checkpoint import CheckpointError, config_for_resume
from torchrl_tg.training.config import compose_config, default_run_name
from torchrl_tg.training.job import run

ROOT = Path(__file__).resolve().parents[1]

BASE = ["env=cartpole", "collector.frames_per_batch=64", "collector.total_frames=768", "algo.num_epochs=1",
        "algo.num_minibatches=2", "eval.episodes=2", "eval.max_steps=40", "eval.interval=128",
        "logger.progress_bar=false", "checkpoint_interval=64"]


def _train_py(overrides, run_dir, cwd):
    return [sys.executable, str(ROOT / "train.py"), *overrides, f"hydra.run.dir={run_dir}"]


def _train_py_here(overrides, run_dir, monkeypatch, capsys) -> tuple[int, str, str]:  # noqa: ARG001
    """``python train.py <overrides> hydra.run.dir=<run_dir>``: its exit code and output.

    In a fresh interpreter: run in this process, Hydra's job logging attaches handlers to the
    test's captured streams, and every later test of the worker then fails on a closed file.
    """
    out = subprocess.run(_train_py(overrides, run_dir, run_dir.parent), capture_output=True, text=True,
                         timeout=300, cwd=run_dir.parent)
    return out.returncode, out.stdout, out.stderr


def _kill_after_checkpoints(cmd, checkpoint: Path, frames: int, cwd, *, seed: int) -> int:
    """Starts ``cmd``, waits until ``checkpoint`` holds at least ``frames`` frames, waits a random
    moment more (mid-batch, mid-log, mid-save), then SIGKILLs it; returns the checkpoint's frames."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            if checkpoint.is_file():
                try:
                    if torch.load(checkpoint, weights_only=True)["frames"] >= frames:
                        break
                except Exception:  # noqa: BLE001  (replaced while being read)
                    pass
            time.sleep(0.01)
        time.sleep(random.Random(seed).uniform(0.0, 0.15))
        assert proc.poll() is None, "the run ended before it could be killed: " + proc.stderr.read()[-2000:]
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    return torch.load(checkpoint, weights_only=True)["frames"]


def _csv_rows(folder: Path) -> dict[str, list[int]]:
    return {str(f.relative_to(folder)): [int(float(line.split(",")[0])) for line in f.read_text().splitlines()]
            for f in sorted((folder / "logs").rglob("*.csv"))}


def _assert_same_run(a: Path, b: Path) -> None:
    """Equal parameters, optimiser state and frames; equal final evaluation; each log row once, the
    same steps as the uninterrupted run's."""
    pa, pb = (torch.load(RunFolder(p).checkpoint, weights_only=True) for p in (a, b))
    assert pa["frames"] == pb["frames"]
    for group in pa["models"]:
        for k, v in pa["models"][group].items():
            assert torch.equal(v, pb["models"][group][k]), (group, k)
    sa, sb = (json.loads(RunFolder(p).summary.read_text()) for p in (a, b))
    assert sa["final_eval"] == sb["final_eval"] and sa["status"] == sb["status"] == "complete"
    rows_a, rows_b = _csv_rows(a), _csv_rows(b)
    assert rows_a.keys() == rows_b.keys()
    for name, steps in rows_b.items():
        assert len(steps) == len(set(steps)), f"{name}: duplicate rows {steps}"
        assert steps == rows_a[name], name


def test_sigkill_then_the_same_command_continues_exactly(tmp_path):
    """SIGKILL ``train.py`` after 3 checkpoints (a random moment later), run the same command again:
    no duplicate log row, parameters and final evaluation equal to an uninterrupted run's."""
    overrides = [*BASE, "algo=tg_ppo", "collector.total_frames=512"]
    run_dir = tmp_path / "killed"
    cmd = _train_py(overrides, run_dir, tmp_path)
    stopped = _kill_after_checkpoints(cmd, RunFolder(run_dir).checkpoint, 192, tmp_path, seed=1)
    assert 192 <= stopped < 512 and not RunFolder(run_dir).preempted.exists()  # no handler ran
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.startswith("complete: 512 frames"), again.stdout
    for line in again.stdout.splitlines()[1:]:  # every printed path exists
        assert Path(line.split(None, 1)[1]).exists(), line
    run(compose_config(overrides), tmp_path / "whole")
    _assert_same_run(tmp_path / "whole", run_dir)


def test_sigkill_a_seed_group_then_rerun_continues_exactly(tmp_path, monkeypatch, capsys):
    """A 2-seed group SIGKILLed after 2 checkpoints (possibly between its two seeds' saves): the
    rerun puts both seeds back to one frame count and ends as the uninterrupted group."""
    overrides = [*BASE, "algo=ppo", "collector.total_frames=384", "num_seeds=2"]
    run_dir = tmp_path / "killed"
    cmd = _train_py(overrides, run_dir, tmp_path)
    _kill_after_checkpoints(cmd, RunFolder(run_dir).seed(0).checkpoint, 128, tmp_path, seed=2)
    code, out, err = _train_py_here(overrides, run_dir, monkeypatch, capsys)
    assert code == 0, err[-3000:]
    assert out.startswith("complete: 384 frames"), out
    printed = [Path(line.split(None, 1)[1]) for line in out.splitlines()[1:]]
    assert RunFolder(run_dir).group_index in printed and len(printed) == 5  # index, 2 summaries, 2 logs
    assert all(p.exists() for p in printed), printed
    run(compose_config(overrides), tmp_path / "whole")
    for seed in (0, 1):
        _assert_same_run(RunFolder(tmp_path / "whole").seed(seed).path, RunFolder(run_dir).seed(seed).path)


def test_group_seeds_one_checkpoint_apart_go_back_to_one_frame_count(tmp_path):
    """The kill between two seeds' saves, made on purpose: seed 0 one checkpoint ahead of seed 1."""
    overrides = [*BASE, "algo=ppo", "collector.total_frames=256", "num_seeds=2"]
    g = RunFolder(tmp_path / "g")
    run(compose_config([*overrides, "stop_after_frames=128"]), g.path)
    run(compose_config([*overrides, "stop_after_frames=192"]), g.path)
    s1 = g.seed(1)
    s1.previous_checkpoint.replace(s1.checkpoint)  # seed 1 back at 128 frames, seed 0 at 192
    assert torch.load(s1.checkpoint, weights_only=True)["frames"] == 128
    run(compose_config(overrides), g.path)
    run(compose_config(overrides), tmp_path / "whole")
    for seed in (0, 1):
        a, b = RunFolder(tmp_path / "whole").seed(seed), g.seed(seed)
        pa, pb = (torch.load(f.checkpoint, weights_only=True) for f in (a, b))
        for k, v in pa["models"]["actor"].items():
            assert torch.equal(v, pb["models"]["actor"][k]), (seed, k)
        steps = _csv_rows(b.path)
        assert all(len(s) == len(set(s)) for s in steps.values())


def test_finished_run_again_does_nothing_and_a_different_config_is_refused(tmp_path):
    overrides = [*BASE, "collector.total_frames=128"]
    first = run(compose_config(overrides), tmp_path)
    rows = _csv_rows(tmp_path)
    again = run(compose_config(overrides), tmp_path)
    assert again["status"] == "complete" and again.get("already_complete") and again["frames"] == 128
    assert _csv_rows(tmp_path) == rows and again["final_eval"] == first["final_eval"]
    with pytest.raises(CheckpointError) as err:
        run(compose_config([*overrides, "algo.gamma=0.9"]), tmp_path)
    assert "\n" not in str(err.value) and "algo.gamma: checkpoint=0.99, this run=0.9" in str(err.value)
    with pytest.raises(CheckpointError, match="extend_budget=true"):
        run(compose_config([*BASE, "collector.total_frames=256"]), tmp_path)


def test_resume_alone_after_stop_after_frames_runs_to_the_budget_in_the_same_folder(tmp_path):
    """``train.py resume=<dir>`` alone: that folder, its stored config, not its old stop_after_frames;
    the evaluation env is in the checkpoint, so the final evaluation equals the uninterrupted run's."""
    overrides = [*BASE, "algo=tg_ppo", "collector.total_frames=256", "eval.interval=64"]
    part = run(compose_config([*overrides, "stop_after_frames=128"]), tmp_path / "run")
    assert part["status"] == "stopped"
    cli = [f"resume={tmp_path / 'run'}"]
    assert Path(compose_config(cli, return_hydra_config=True).hydra.run.dir) == tmp_path / "run"
    cfg = config_for_resume(compose_config(cli), cli)  # what train.py runs, in that folder
    assert cfg.stop_after_frames is None and cfg.env.name == "cartpole"
    out = run(cfg, tmp_path / "run")
    assert out["status"] == "complete" and out["frames"] == 256
    run(compose_config(overrides), tmp_path / "whole")
    _assert_same_run(tmp_path / "whole", tmp_path / "run")


def test_budget_extension_is_explicit_and_recorded(tmp_path):
    run(compose_config([*BASE, "collector.total_frames=128"]), tmp_path)
    out = run(compose_config([*BASE, "collector.total_frames=256", "extend_budget=true"]), tmp_path)
    assert out["status"] == "complete" and out["frames"] == 256
    assert out["budget_extensions"] == [{"at_frames": 128, "from": 128, "to": 256}]
    assert json.loads(RunFolder(tmp_path).summary.read_text())["budget_extensions"] == out["budget_extensions"]
    stored = torch.load(RunFolder(tmp_path).checkpoint, weights_only=True)
    assert stored["extra"]["budget_extensions"] == out["budget_extensions"]
    assert all(len(s) == len(set(s)) for s in _csv_rows(tmp_path).values())
    with pytest.raises(CheckpointError, match="only grow"):
        run(compose_config([*BASE, "collector.total_frames=192", "extend_budget=true"]), tmp_path)


def test_failed_command_leaves_no_folder(tmp_path, monkeypatch, capsys):
    """A config error, and a refused continuation: no new folder, and the existing run untouched."""
    run_dir = tmp_path / "bad"
    code, _out, err = _train_py_here([*BASE, "env.noise.std=-1"], run_dir, monkeypatch, capsys)
    assert code != 0 and "env.noise.std" in err
    assert not run_dir.exists()
    good = tmp_path / "good"
    run(compose_config([*BASE, "collector.total_frames=64"]), good)
    before = sorted(p.relative_to(good) for p in good.rglob("*"))
    code, _out, err = _train_py_here([*BASE, "collector.total_frames=64", "algo.gamma=0.5"], good, monkeypatch, capsys)
    assert code != 0 and "algo.gamma" in err
    assert sorted(p.relative_to(good) for p in good.rglob("*") if p.name != "train.log") == before


def test_run_names_tell_runs_apart():
    names = {default_run_name(compose_config(o)) for o in (
        ["algo=ppo"], ["algo=ppo", "env.noise.distribution=uniform"], ["algo=ppo", "env.noise.distribution=none"],
        ["algo=tg_ppo"], ["algo=tg_ppo", "adversary.kl_target=0.01"], ["algo=tg_ppo", "adversary.kl_target=null"],
        ["algo=ppo", "env.noise.std=0.1"], ["algo=ppo", "env=inverted_pendulum"], ["algo=ppo", "seed=1"])}
    assert len(names) == 9, names
    assert default_run_name(compose_config(["algo=tg_ppo", "adversary.kl_target=null", "adversary.beta=0.5"])) \
        == "tg_ppo-beta0.5_hopper_gaussian0.01_s0"
