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

#: machine type -> case -> group -> [sum, sum of |.|]; the same code rounds differently on another
#: CPU vendor or instruction set (MKL's kernel dispatch, MuJoCo): measured 1e-8..7e-8 relative
#: between the first recording machine and an AMD EPYC (both recorded with cc8a18b's code)
RECORDINGS = {k: v for k, v in json.loads((Path(__file__).parent / "data" / "golden_checksums.json").read_text()).items()
              if not k.startswith("_")}
CASES = sorted(next(iter(RECORDINGS.values())))
#: across machine types: far below what any change to the update's maths moves after two batches
#: (one Adam step moves a parameter sum by ~1e-4 of its size) and far above the measured rounding
CROSS_MACHINE_RTOL = 1e-6


def numerics_signature() -> str:
    """``"<cpu vendor> <torch cpu capability>"``, e.g. ``"AuthenticAMD AVX2"`` (the recordings' key)."""
    vendor = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id"):
                vendor = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{vendor} {torch.backends.cpu.get_cpu_capability()}"
TINY = ["collector.frames_per_batch=128", "collector.total_frames=256", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
        "logger=none", "logger.progress_bar=false"]

#: the adversary's settings at cc8a18b: a fixed beta of 1 (``adversary.kl_target`` did not exist),
#: nominal collection, the unclipped transition-gradient surrogate
RECORDED_WITH = {"kl_target": None, "beta": 1.0, "collection": "nominal", "clip_epsilon": None}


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


@pytest.mark.parametrize("case", CASES)
def test_parameters_after_two_batches_match_golden(tmp_path, case):
    """Bitwise (up to float64 summation order) on a machine type with a recording; elsewhere within
    ``CROSS_MACHINE_RTOL`` of the nearest recording (record one with cc8a18b's code to tighten it)."""
    env, algo, collector = case.split("-")
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector={collector}", *TINY])
    if has_adversary(cfg):
        for field, value in RECORDED_WITH.items():
            cfg.adversary[field] = value
    run(cfg, tmp_path)
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    got = _checksum(state["models"])
    here = RECORDINGS.get(numerics_signature())
    candidates = [here] if here is not None else list(RECORDINGS.values())
    # bitwise-equal parameters give equal float64 sums; allow only summation-order rounding
    rel = 1e-12 if here is not None else CROSS_MACHINE_RTOL

    def matches(golden: dict) -> bool:
        return set(got) == set(golden[case]) and all(
            got[g][0] == pytest.approx(t, rel=rel, abs=1e-12) and got[g][1] == pytest.approx(a, rel=rel)
            for g, (t, a) in golden[case].items())

    assert any(matches(golden) for golden in candidates), (
        f"{case} on {numerics_signature()!r}: {got} matches no recording (rel {rel}): "
        f"{[golden[case] for golden in candidates]}")
