"""Bad input fails early and clearly (issue 26, item 5): each case raises an error naming the
argument, where it used to be accepted and silently wrong (or failed deep inside torch/gymnasium)."""

from __future__ import annotations

import sys

import pytest
import torch

from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import check_env_id, make_single_env

TINY = [
    "env=cartpole",
    "collector.frames_per_batch=64",
    "collector.total_frames=64",
    "algo.num_epochs=1",
    "algo.num_minibatches=2",
    "eval.episodes=1",
    "eval.max_steps=10",
    "eval.interval=64",
    "logger.progress_bar=false",
]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One CartPole PPO run of one 64-frame batch (about a second)."""
    from torchrl_tg.training.job import run

    folder = tmp_path_factory.mktemp("run") / "cartpole"
    run(compose_config(TINY), folder)
    return folder


# ------------------------------------------------------------------ env.id names a module to import
def test_an_env_id_with_a_module_is_refused_before_any_import(monkeypatch):
    monkeypatch.delitem(sys.modules, "tg_never_imported", raising=False)
    with pytest.raises(ValueError, match=r"env.id='tg_never_imported:Foo-v0' names a module"):
        check_env_id("tg_never_imported:Foo-v0")
    cfg = compose_config(TINY).env
    cfg.id = "tg_never_imported:Foo-v0"  # what a checkpoint's config could say
    with pytest.raises(ValueError, match="env.id"):
        make_single_env(cfg)
    assert "tg_never_imported" not in sys.modules


def test_the_evaluation_refuses_a_checkpoint_whose_env_id_imports_a_module(tiny_run, tmp_path, monkeypatch):
    monkeypatch.delitem(sys.modules, "this", raising=False)
    from torchrl_tg.evaluation.runs import RunError, load_run
    from torchrl_tg.run_folder import RunFolder

    payload = torch.load(RunFolder(tiny_run).checkpoint, weights_only=False)
    payload["config"]["env"]["id"] = "this:Foo-v0"
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    with pytest.raises(RunError, match=r"env.id='this:Foo-v0' names a module to import \('this'\)"):
        load_run(bad)
    assert "this" not in sys.modules
