"""Golden numbers: parameter checksums after 2 batches, recorded before the trainer redesign.

``tests/data/golden_checksums.json`` was written by the pre-redesign ``train.run`` (commit cc8a18b)
for PPO and TG-PPO on CartPole and Hopper with both collectors. A refactor that changes any number
a seed produces fails here. Defaults changed on purpose since then are pinned back to the values
the checksums were recorded with (``RECORDED_WITH``), so the test keeps guarding the code, not the
defaults.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from torchrl_tg.training.config import compose_config, has_adversary
from torchrl_tg.training.trainer import run

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_checksums.json").read_text())
TINY = ["collector.frames_per_batch=128", "collector.total_frames=256", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
        "logger=none", "logger.progress_bar=false"]

#: the adversary's settings at cc8a18b: a fixed beta of 1 (``adversary.kl_target`` did not exist),
#: nominal collection
RECORDED_WITH = {"kl_target": None, "beta": 1.0, "collection": "nominal"}


def _checksum(models: dict) -> dict[str, list[float]]:
    out = {}
    for group, state in models.items():
        total = absolute = 0.0
        for key in sorted(state):
            v = state[key]
            if torch.is_tensor(v) and v.is_floating_point():
                total += float(v.double().sum())
                absolute += float(v.double().abs().sum())
        out[group] = [total, absolute]
    return out


@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_parameters_after_two_batches_match_golden(tmp_path, case):
    env, algo, collector = case.split("-")
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector={collector}", *TINY])
    if has_adversary(cfg):
        for field, value in RECORDED_WITH.items():
            cfg.adversary[field] = value
    run(cfg, tmp_path)
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    got = _checksum(state["models"])
    assert set(got) == set(GOLDEN[case])
    for group, (total, absolute) in GOLDEN[case].items():
        # bitwise-equal parameters give equal float64 sums; allow only summation-order rounding
        assert got[group][0] == pytest.approx(total, rel=1e-12, abs=1e-12), group
        assert got[group][1] == pytest.approx(absolute, rel=1e-12), group
