"""The training run end to end with tiny budgets: smoke runs, exact resume, refusals, wandb offline."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from tests.tiny import TINY_RUN
from torchrl_tg.training import job as train
from torchrl_tg.training.build import from_config
from torchrl_tg.training.checkpoint import CheckpointError
from torchrl_tg.training.config import ConfigError, compose_config, has_adversary
from torchrl_tg.training.trainer import NonFiniteError

ROOT = Path(__file__).resolve().parents[1]

TINY = TINY_RUN


def compose_cfg(overrides):
    return compose_config(overrides)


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
    assert data["config"]["algo"]["name"] == "ppo"
    assert has_adversary(data["config"]) == (algo == "tg_ppo")
    assert data["status"] == "complete"
    assert "return_mean" in data["final_eval"]
    scalars = tmp_path / "logs"
    names = {p.relative_to(scalars).as_posix() for p in scalars.rglob("*.csv")}
    assert any("/train/" in n for n in names) and any("/eval/" in n for n in names)
    assert any("/time/" in n for n in names)
    if algo == "tg_ppo":
        assert any("/adversary/kl" in n for n in names)
        assert any("/adversary/ratio_mean" in n for n in names)


@pytest.mark.parametrize("algo", ["ac", "pg", "tg_ac", "tg_pg"])
def test_other_algorithms_run(tmp_path, algo):
    cfg = compose_cfg(["env=cartpole", f"algo={algo}", *TINY[:2], *TINY[4:]])
    assert train.run(cfg, tmp_path)["frames"] == 256


@pytest.mark.parametrize(
    "env,algo,collector,noise",
    [("hopper", "ppo", "single", "gaussian"), ("cartpole", "tg_ppo", "single", "gaussian"),
     ("hopper", "tg_ppo", "vector", "gaussian"),
     # kl_ball: each env's episode kernel is in the checkpoint (transform state / collector state)
     ("hopper", "ppo", "single", "kl_ball"), ("hopper", "ppo", "vector", "kl_ball")],
)
def test_resume_is_exact(tmp_path, env, algo, collector, noise):
    base = [f"env={env}", f"algo={algo}", f"collector={collector}", f"env.noise.distribution={noise}", *TINY[2:],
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
    printed = train.written_outputs(tmp_path)  # what train.py prints: paths that exist (issue 26)
    assert tmp_path / "wandb_run.json" in printed["logs"] and tmp_path / "summary.json" in printed["summary"]
    assert all(p.exists() for paths in printed.values() for p in paths)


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
    from torchrl_tg.training.config import method_label

    assert {method_label(json.loads(p.read_text())["config"]) for p in summaries} == {"ppo", "tg_ppo"}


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


def test_resume_alone_continues_with_the_stored_config(tmp_path):
    """``train.py resume=<dir>`` with no other override: the checkpoint's config, exact continuation."""
    from torchrl_tg.training.checkpoint import config_for_resume

    base = ["env=cartpole", "algo=tg_ppo", *TINY, "collector.total_frames=512", "checkpoint_interval=128"]
    full = train.run(compose_cfg(base), tmp_path / "full")
    train.run(compose_cfg([*base, "stop_after_frames=256"]), tmp_path / "part1")
    cli = [f"resume={tmp_path / 'part1'}"]
    cfg = config_for_resume(compose_cfg(cli), cli)  # composed from defaults (Hopper PPO) + resume only
    # stop_after_frames is this invocation's (issue 26): not restored, so the run goes on to its budget
    assert cfg.env.id == "CartPole-v1" and has_adversary(cfg) and cfg.stop_after_frames is None
    part2 = train.run(config_for_resume(compose_cfg(cli), cli), tmp_path / "part2")
    assert full["frames"] == part2["frames"] == 512
    a, b = _params(tmp_path / "full"), _params(tmp_path / "part2")
    for group in a["models"]:
        for k, v in a["models"][group].items():
            assert torch.equal(v, b["models"][group][k]), (group, k)
    # an override that changes the maths is refused, naming the field and both values
    cli = [f"resume={tmp_path / 'part1'}", "algo.gamma=0.9"]
    with pytest.raises(CheckpointError, match=r"algo.gamma: checkpoint=0.99, this run=0.9"):
        train.run(config_for_resume(compose_cfg(cli), cli), tmp_path / "part3")


def test_corrupt_checkpoint_gives_one_line(tmp_path):
    train.run(compose_cfg(["env=cartpole", *TINY]), tmp_path / "a")
    path = tmp_path / "a" / "checkpoints" / "last.pt"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated, as by a full disk or a killed copy
    with pytest.raises(CheckpointError) as err:
        train.run(compose_cfg(["env=cartpole", *TINY, f"resume={tmp_path / 'a'}"]), tmp_path / "b")
    message = str(err.value)
    assert "\n" not in message and str(path) in message and "truncated or corrupt" in message


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    """A NaN reward in the 3rd batch: the run stops naming the loss and the frame; the checkpoint
    of batch 2 is not overwritten."""
    cfg = compose_cfg(["env=cartpole", "algo=tg_ppo", *TINY, "collector.total_frames=512",
                       "checkpoint_interval=128"])
    trainer, _ = from_config(cfg, tmp_path)

    def poison(batch):
        if trainer.iteration == 3:
            batch["next", "reward"][..., 0, :] = float("nan")

    trainer.register_op("on_batch", poison)
    ckpt = tmp_path / "checkpoints" / "last.pt"
    with pytest.raises(NonFiniteError, match=r"non-finite loss_\w+ .* at frame 384"):
        try:
            trainer.train()
        finally:
            trainer.close()
    assert torch.load(ckpt, weights_only=True)["frames"] == 256


def test_preemption_signal_checkpoints_and_a_rerun_resumes_exactly(tmp_path):
    """SIGTERM to a running ``train.py``: checkpoint, clean exit, PREEMPTED marker; the same command
    again (a requeued job) continues to the same parameters as an uninterrupted run."""
    import signal
    import subprocess
    import time

    overrides = ["env=cartpole", "algo=tg_ppo", *TINY, "collector.total_frames=1280",
                 "checkpoint_interval=128", "eval.interval=100000"]
    run_dir = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), *overrides, f"hydra.run.dir={run_dir}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    ckpt = run_dir / "checkpoints" / "last.pt"
    deadline = time.time() + 300
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    assert out.startswith("preempted"), out
    assert (run_dir / "PREEMPTED").is_file() and not (run_dir / "summary.json").exists()
    stopped_at = torch.load(ckpt, weights_only=True)["frames"]
    assert 0 < stopped_at < 1280  # signalled after the first of 10 batches
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.startswith("complete: 1280 frames"), again.stdout
    assert not (run_dir / "PREEMPTED").exists()
    train.run(compose_cfg(overrides), tmp_path / "full")
    a, b = _params(tmp_path / "full"), _params(run_dir)
    for group in a["models"]:
        for k, v in a["models"][group].items():
            assert torch.equal(v, b["models"][group][k]), (group, k)


def test_submitit_style_requeue_handler_runs_after_the_checkpoint(tmp_path):
    """submitit installs its own SIGUSR2 handler (requeue); the trainer saves first, then calls it."""
    import os
    import signal
    import threading
    import time

    overrides = ["env=cartpole", "algo=ppo", *TINY, "collector.total_frames=12800", "checkpoint_interval=128",
                 "eval.interval=100000"]
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    seen = {}

    def requeue(signum, frame):  # what submitit's handler would do: requeue the same job
        seen["signal"] = signum
        seen["checkpoint_frames"] = torch.load(ckpt, weights_only=True)["frames"]
        seen["marker"] = (tmp_path / "run" / "PREEMPTED").is_file()

    def send_when_checkpointed():
        deadline = time.time() + 120
        while not ckpt.exists() and time.time() < deadline:
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGUSR2)

    previous = signal.signal(signal.SIGUSR2, requeue)
    try:
        threading.Thread(target=send_when_checkpointed, daemon=True).start()
        summary = train.run(compose_cfg(overrides), tmp_path / "run")
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert summary["status"] == "preempted" and seen["signal"] == signal.SIGUSR2
    assert seen["marker"] and seen["checkpoint_frames"] == summary["frames"] < 12800
    assert signal.getsignal(signal.SIGUSR2) is previous  # handlers restored


def test_summary_records_the_commit_the_run_started_with(tmp_path, monkeypatch):
    """A long run's checkout may move on while it trains: ``summary.json`` names the commit read
    when training started, not the one at the end."""
    ckpt = tmp_path / "checkpoints" / "last.pt"
    monkeypatch.setattr(train, "code_commit", lambda: "later" if ckpt.is_file() else "started-with")
    summary = train.run(compose_cfg(["env=cartpole", *TINY]), tmp_path)
    assert summary["commit"] == "started-with"
    assert json.loads((tmp_path / "summary.json").read_text())["commit"] == "started-with"
