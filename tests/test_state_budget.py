"""``experiments/state/`` keeps to its retention rule (``experiments/state/README.md``): 16 MB in all
while the MuJoCo campaign's groups in progress keep their full checkpoints (5 MB otherwise), and a
finished training's checkpoint holds its policy, not its optimiser or collector state."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

STATE = Path(__file__).resolve().parents[1] / "experiments" / "state"
BUDGET_BYTES = 16 * 2**20
#: what :func:`torchrl_tg.evaluation.runs.load_run` reads from a checkpoint
POLICY_KEYS = {"format_version", "config", "models", "frames", "extra"}


def _checkpoints() -> list[Path]:
    return sorted(STATE.glob("**/checkpoints/**/*.pt"))


def _finished(pt: Path) -> bool:
    """A seed that trained to its budget (``summary.json`` written at the end); unfinished runs keep
    what resumes them."""
    run = pt.parent.parent if pt.parent.name == "checkpoints" else pt.parent.parent.parent
    return (run / "summary.json").is_file() and not (run / "PREEMPTED").exists()


def test_git_commits_the_checkpoints_kept_here():
    """The budget is measured on disk; what is ignored by git would be measured and never committed
    (the MuJoCo campaign's checkpoints were, until ``.gitignore`` excepted this folder from ``*.pt``)."""
    import subprocess

    root = STATE.parents[1]
    if subprocess.run(["git", "-C", str(root), "rev-parse", "--git-dir"], capture_output=True).returncode:
        pytest.skip("not a git work tree")
    for rel in ("mujoco/hopper_v4/ppo/s0/checkpoints/last.pt", "evaluation/hopper/ppo-G/s0/checkpoints/last.pt",
                # the logs too (the root .gitignore's ``logs/`` kept the campaign's out until the seventh session)
                "mujoco/hopper_v4/ppo/s0/logs/ppo_hopper_v4_s0/scalars/train/episode_return.csv"):
        path = (STATE / rel).relative_to(root)
        ignored = subprocess.run(["git", "-C", str(root), "check-ignore", "-q", str(path)]).returncode == 0
        assert not ignored, f"{path} is ignored by git: experiments/state would not be resumable from a clone"
    # and whatever a save wrote here that these paths do not name
    ignored = subprocess.run(["git", "-C", str(root), "ls-files", "--others", "--ignored", "--exclude-standard", "--",
                              str(STATE.relative_to(root))], capture_output=True, text=True, check=True).stdout.split()
    assert not ignored, f"ignored by git, so never committed: {ignored[:3]} ({len(ignored)} files)"


def test_state_fits_its_budget():
    total = sum(p.stat().st_size for p in STATE.rglob("*") if p.is_file())
    assert total <= BUDGET_BYTES, f"experiments/state holds {total / 2**20:.1f} MB (budget 16 MB): prune or delete"


@pytest.mark.parametrize("pt", _checkpoints(), ids=lambda p: str(p.relative_to(STATE)))
def test_finished_checkpoints_hold_the_policy_only(pt):
    if not _finished(pt):
        pytest.skip("an unfinished run keeps its optimiser and collector state")
    payload = torch.load(pt, weights_only=True, map_location="cpu")
    assert set(payload) <= POLICY_KEYS, f"{sorted(set(payload) - POLICY_KEYS)}: prune to {sorted(POLICY_KEYS)}"
    assert {"config", "models", "frames"} <= set(payload)


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs MuJoCo")
def test_a_kept_policy_loads():
    from torchrl_tg.evaluation.runs import load_run

    run = load_run(STATE / "evaluation" / "hopper" / "tg_ppo" / "s0")
    assert (run.algorithm, run.env, run.frames) == ("tg_ppo", "Hopper-v5", 200_704)
