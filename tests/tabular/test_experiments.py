"""The experiments' library function with tiny budgets (the committed results use full budgets).

``run_experiment`` returns the summary and tables and writes exactly those when given ``out``.
The command line over it is tested in ``tests/test_cli.py``.
"""

from __future__ import annotations

import csv
import json

import pytest

from torchrl_tg.tabular.experiments import EXPERIMENTS, run_experiment


def _same_table(path, rows):
    with path.open(newline="") as f:
        read = list(csv.DictReader(f))
    assert len(read) == len(rows) and list(read[0]) == list(rows[0])
    for got, want in zip(read, rows, strict=True):
        for key, value in want.items():
            if isinstance(value, str):
                assert got[key] == value, key
            else:
                assert float(got[key]) == pytest.approx(float(value), rel=1e-12, abs=0), key


@pytest.mark.parametrize("name", ["fixed-policy", "larger-maps"])
def test_run_experiment_returns_what_it_writes(tmp_path, name):
    res = run_experiment(name, out=tmp_path / "out", quick=True)
    stem = name.replace("-", "_")
    out = tmp_path / "out"
    assert res["name"] == name
    assert json.loads((out / f"{stem}.json").read_text()) == json.loads(json.dumps(res["summary"]))
    assert (out / f"{stem}.png").stat().st_size > 0
    assert {p.stem for p in out.glob("*.csv")} == set(res["tables"])
    for table, rows in res["tables"].items():
        _same_table(out / f"{table}.csv", rows)
    if name == "fixed-policy":
        summary = res["summary"]
        # exact descent from the nominal kernel reaches the penalised adversary
        assert summary["descent"]["exact"]["max_row_diff_to_exact"] < 1e-3
        assert summary["descent"]["exact"]["Q"][0] < 0.6
        assert summary["ascent"]["exact"]["Q"][0] > 0.6


def test_without_out_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = run_experiment("larger-maps", quick=True)
    assert list(tmp_path.iterdir()) == []
    assert res["summary"]["8x8"]["episodes"] == 500  # quick: 10 iterations x 50 episodes
    # the per-experiment function returns the same summary (seeded: bitwise the same numbers)
    assert EXPERIMENTS["larger-maps"](quick=True)["4x4"]["J_exact_penalized"] == (
        res["summary"]["4x4"]["J_exact_penalized"])


def test_unknown_experiment_is_named():
    with pytest.raises(ValueError, match="unknown name 'nope'"):
        run_experiment("nope")


@pytest.mark.slow
def test_policy_change_quick(tmp_path):
    summary = EXPERIMENTS["policy-change"](tmp_path, quick=True)
    assert summary["nominal_action_at_0"] == "down"
    assert 0.01 < summary["radius_switch"] < 0.05
    assert (tmp_path / "policy_change.csv").exists()
