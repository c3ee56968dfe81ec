"""Smoke tests of the experiment CLI with tiny budgets (the committed results use full budgets)."""

from __future__ import annotations

import json

import pytest

from torchrl_tg.tabular.experiments import main


@pytest.mark.parametrize("name", ["fixed-policy", "larger-maps"])
def test_experiment_cli_quick(tmp_path, name, capsys):
    summary = main([name, "--out", str(tmp_path), "--quick"])
    stem = name.replace("-", "_")
    assert (tmp_path / f"{stem}.json").exists() and (tmp_path / f"{stem}.png").stat().st_size > 0
    assert json.loads((tmp_path / f"{stem}.json").read_text()) == json.loads(json.dumps(summary))
    if name == "fixed-policy":
        # exact descent from the nominal kernel reaches the penalised adversary
        assert summary["descent"]["exact"]["max_row_diff_to_exact"] < 1e-3
        assert summary["descent"]["exact"]["Q"][0] < 0.6
        assert summary["ascent"]["exact"]["Q"][0] > 0.6
    capsys.readouterr()


@pytest.mark.slow
def test_policy_change_cli_quick(tmp_path):
    summary = main(["policy-change", "--out", str(tmp_path), "--quick"])
    assert summary["nominal_action_at_0"] == "down"
    assert 0.01 < summary["radius_switch"] < 0.05
    assert (tmp_path / "policy_change.csv").exists()
