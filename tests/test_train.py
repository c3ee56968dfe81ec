"""train.py end to end with tiny budgets: smoke runs, exact resume, refusals, wandb offline."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import train  # noqa: E402
from torchrl_tg.training.checkpoint import CheckpointError  # noqa: E402
from torchrl_tg.training.config import ConfigError, register_configs  # noqa: E402

TINY = [
    "collector.frames_per_batch=128",
    "collector.total_frames=256",
    "algo.num_epochs=2",
    "algo.num_minibatches=4",
    "eval.episodes=1",
    "eval.max_steps=30",
    "eval.interval=128",
    "logger.progress_bar=false",
]


def compose_cfg(overrides):
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def _params(path):
    state = torch.load(Path(path) / "checkpoints" / "last.pt", weights_only=True)
    return state


@pytest.mark.parametrize("env", ["cartpole", "hopper"])
@pytest.mark.parametrize("algo", ["ppo", "tg_ppo"])
@pytest.mark.parametrize("collector", ["vector", "single"])
def test_smoke(tmp_path, env, algo, collector):
    cfg = compose_cfg([f"env={env}", f"algo={algo}", f"collector={collector}", *TINY])
    summary = train.run(cfg, tmp_path)
    assert summary["frames"] == 256
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["config"]["algo"]["name"] == algo
    assert "return_mean" in data["final_eval"]
    scalars = tmp_path / "logs"
    names = {p.relative_to(scalars).as_posix() for p in scalars.rglob("*.csv")}
    assert any("/train/" in n for n in names) and any("/eval/" in n for n in names)
    assert any("/time/" in n for n in names)
    if algo.startswith("tg_"):
        assert any("/adversary/kl" in n for n in names)
        assert any("/adversary/ratio_mean" in n for n in names)


@pytest.mark.parametrize("algo", ["ac", "pg", "tg_ac", "tg_pg"])
def test_other_algorithms_run(tmp_path, algo):
    cfg = compose_cfg(["env=cartpole", f"algo={algo}", *TINY[:2], *TINY[4:]])
    assert train.run(cfg, tmp_path)["frames"] == 256


@pytest.mark.parametrize(
    "env,algo,collector",
    [("hopper", "ppo", "single"), ("cartpole", "tg_ppo", "single"), ("hopper", "tg_ppo", "vector")],
)
def test_resume_is_exact(tmp_path, env, algo, collector):
    base = [f"env={env}", f"algo={algo}", f"collector={collector}", *TINY[2:],
            "collector.frames_per_batch=128", "collector.total_frames=512", "checkpoint_interval=128"]
    full = train.run(compose_cfg(base), tmp_path / "full")
    train.run(compose_cfg([*base, "stop_after_frames=256"]), tmp_path / "part1")
    part2 = train.run(compose_cfg([*base, f"resume={tmp_path / 'part1'}"]), tmp_path / "part2")
    assert full["frames"] == part2["frames"] == 512
    a, b = _params(tmp_path / "full"), _params(tmp_path / "part2")
    assert a["frames"] == b["frames"] == 512
    for group in a["models"]:
        for k, v in a["models"][group].items():
            assert torch.equal(v, b["models"][group][k]), (group, k)


def test_resume_refuses_incompatible_config(tmp_path):
    train.run(compose_cfg(["env=cartpole", *TINY]), tmp_path / "a")
    with pytest.raises(CheckpointError, match="algo.hidden_sizes"):
        train.run(
            compose_cfg(["env=cartpole", *TINY, "algo.hidden_sizes=[32,32]",
                         f"resume={tmp_path / 'a'}"]),
            tmp_path / "b",
        )
    assert (tmp_path / "a" / "checkpoints" / "last.pt").is_file()  # nothing already written is lost
    with pytest.raises(CheckpointError, match="no checkpoint"):
        train.run(compose_cfg(["env=cartpole", *TINY, f"resume={tmp_path / 'nowhere'}"]), tmp_path / "c")


def test_bad_input_fails_before_env_is_built(tmp_path):
    with pytest.raises(ConfigError, match="env.noise.std"):
        train.run(compose_cfg(["env=cartpole", *TINY, "env.noise.std=-1"]), tmp_path)
    assert not (tmp_path / "logs").exists()


@pytest.mark.skipif(importlib.util.find_spec("wandb") is None, reason="wandb not installed")
def test_wandb_offline(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    cfg = compose_cfg(["env=cartpole", *TINY, "logger=wandb"])
    train.run(cfg, tmp_path)
    assert list(tmp_path.rglob("offline-run-*")), "no offline wandb run written"


def test_robustness_cli_evaluates_runs(tmp_path):
    from torchrl_tg.training import robustness

    for algo in ("ppo", "tg_ppo"):
        train.run(compose_cfg(["env=cartpole", f"algo={algo}", *TINY]), tmp_path / algo)
    robustness.main([str(tmp_path / "ppo"), str(tmp_path / "tg_ppo"), "--std", "0.01", "0.1",
                     "--episodes", "2", "--out", str(tmp_path / "out")])
    summary = json.loads((tmp_path / "out" / "robustness.json").read_text())
    assert set(summary["CartPole-v1"]) == {"ppo-G", "tg_ppo"}
    assert set(summary["CartPole-v1"]["tg_ppo"]) == {"0.01", "0.1"}
    assert (tmp_path / "out" / "robustness.png").stat().st_size > 0
    rows = (tmp_path / "out" / "robustness.csv").read_text().splitlines()
    assert len(rows) == 1 + 4

    from torchrl_tg.training import summarize

    summarize.main([str(tmp_path / "ppo"), str(tmp_path / "tg_ppo"), "--out", str(tmp_path / "sum")])
    table = json.loads((tmp_path / "sum" / "summary.json").read_text())
    assert table["CartPole-v1"]["tg_ppo"]["seeds"] == 1
    assert (tmp_path / "sum" / "curves.png").stat().st_size > 0


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_joblib_launcher") is None,
                    reason="hydra-joblib-launcher not installed")
def test_multirun_sweep_with_joblib(tmp_path):
    import subprocess

    cmd = [sys.executable, str(ROOT / "train.py"), "-m", "hydra/launcher=joblib",
           "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={tmp_path}", "env=cartpole",
           "algo=ppo,tg_ppo", "logger=none", *[o for o in TINY if not o.startswith("logger")]]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    summaries = sorted(tmp_path.rglob("summary.json"))
    assert len(summaries) == 2
    assert {json.loads(p.read_text())["config"]["algo"]["name"] for p in summaries} == {"ppo", "tg_ppo"}


@pytest.mark.parametrize("every,steps,expected", [(1, 1, 8), (2, 1, 4), (4, 3, 6)])
def test_adversary_schedule(tmp_path, every, steps, expected):
    """1 batch x 2 epochs x 4 minibatches = 8 agent steps; the adversary steps on every n-th."""
    cfg = compose_cfg(["env=cartpole", "algo=tg_ppo", *TINY, "collector.total_frames=128",
                       f"adversary.update_every={every}", f"adversary.steps_per_round={steps}"])
    train.run(cfg, tmp_path)
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    agent_steps = {float(s["step"]) for s in state["optimizers"]["agent"]["state"].values()}
    adv_steps = {float(s["step"]) for s in state["optimizers"]["adversary"]["state"].values()}
    assert agent_steps == {8.0} and adv_steps == {float(expected)}


@pytest.mark.parametrize("collector", ["vector", "single"])
def test_adversarial_collection_trains(tmp_path, collector):
    """collection=adversarial: the env draws its noise from the live adversary, which still learns."""
    cfg = compose_cfg(["env=hopper", "algo=tg_ppo", f"collector={collector}", *TINY,
                       "adversary.collection=adversarial", "adversary.lr=1e-2"])
    train.run(cfg, tmp_path)
    kl = (next(tmp_path.rglob("adversary/kl.csv"))).read_text().splitlines()
    assert float(kl[-1].split(",")[1]) > 0  # the adversary moved away from the nominal kernel
    ratio = (next(tmp_path.rglob("adversary/ratio_mean.csv"))).read_text().splitlines()
    assert float(ratio[-1].split(",")[1]) > 0
