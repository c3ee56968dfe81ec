"""The summary statistics of ``benchmarks/seed_ratio_lockstep.py`` (aggregate ratio, bootstrap interval)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    sys.path.insert(0, str(ROOT / "benchmarks"))  # its sibling seed_configs, as when run as a script
    spec = importlib.util.spec_from_file_location("seed_ratio_lockstep", ROOT / "benchmarks" / "seed_ratio_lockstep.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pair(single, group):
    return {"single_fps_per_core": single, "group_fps_per_core": group,
            "ratios": [g / s for g, s in zip(group, single)],
            "median_ratio": sorted(g / s for g, s in zip(group, single))[len(single) // 2]}


def test_aggregate_ratio_is_all_frames_over_all_cpu_seconds():
    lock = _module()
    S, fpb = 4, 100.0
    pairs = [_pair([100.0, 50.0], [300.0, 300.0]), _pair([200.0, 100.0], [400.0, 200.0])]
    single_s = sum(fpb / f for p in pairs for f in p["single_fps_per_core"])
    group_s = sum(S * fpb / f for p in pairs for f in p["group_fps_per_core"])
    expected = (S * fpb * 4 / group_s) / (fpb * 4 / single_s)
    out = lock.summarize(pairs, S, boot=200)
    assert out["aggregate_ratio"] == pytest.approx(expected, abs=1e-3)
    lo, hi = out["median_ratio_ci95"]
    assert lo <= out["median_ratio"] <= hi
    assert out["min_ratio"] == 2.0 and out["max_ratio"] == 6.0


def test_constant_ratios_give_a_point_interval_and_resummarize_reads_pair_lines(tmp_path, capsys):
    lock = _module()
    pairs = [_pair([100.0, 80.0, 90.0], [420.0, 336.0, 378.0]) for _ in range(3)]  # every ratio 4.2
    out = lock.summarize(pairs, 8, boot=100)
    assert out["median_ratio"] == out["median_ratio_ci95"][0] == out["median_ratio_ci95"][1] == 4.2
    path = tmp_path / "runs.jsonl"
    lines = [{"env": "hopper", "algo": "ppo", "S": 8, "pair": i, **p} for i, p in enumerate(pairs)]
    lines.append({"env": "hopper", "algo": "ppo", "S": 8, "summary": True, "median_ratio": 0.0})  # ignored
    path.write_text("".join(json.dumps(d) + "\n" for d in lines))
    lock.main(["x", "x", "8", "--summarize", str(path)])
    printed = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(printed) == 1 and printed[0]["pairs"] == 3 and printed[0]["median_ratio"] == 4.2


def test_group_sizes_below_two_are_refused():
    with pytest.raises(SystemExit):
        _module().main(["ppo", "cartpole", "1"])
