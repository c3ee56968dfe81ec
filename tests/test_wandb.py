"""wandb, offline: the group (a sweep's, a seed group's), the stored run id, and the evaluation's
results attached to the training runs (``torchrl-tg-evaluate --wandb``).

The offline runs are read back from wandb's own files: ``run-<id>.wandb`` is a LevelDB-style log of
protobuf ``Record`` messages (wandb's ``wandb_internal.proto``), which
``torchrl_tg.evaluation.wandb_results.wandb_records`` reads.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.skipif(importlib.util.find_spec("wandb") is None, reason="wandb not installed")

TINY = ["env=cartpole", "collector.frames_per_batch=128", "collector.total_frames=128", "algo.num_epochs=1",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=20", "eval.interval=128",
        "logger=wandb", "logger.progress_bar=false"]


def offline_runs(root: Path, run_id: str, timeout: float = 60.0) -> list[dict]:
    """Each offline run folder of ``run_id`` under ``root``: its run record and summary keys.

    wandb's offline writer can still be flushing a run's file after ``finish`` returns on a busy
    machine (seen under xdist): each file is read once it holds its run record and its size has
    stopped changing for a second, waiting at most ``timeout`` seconds in all."""
    import time

    from torchrl_tg.evaluation.wandb_results import wandb_records

    deadline = time.time() + timeout
    found = []
    for f in sorted(root.rglob(f"offline-run-*-{run_id}/run-{run_id}.wandb")):
        recs: list = []
        while True:
            size = f.stat().st_size
            time.sleep(1.0)
            try:
                recs = wandb_records(f)
                complete = any(r.WhichOneof("record_type") == "run" for r in recs)
            except Exception:  # noqa: BLE001  (a file still being written)
                complete = False
            if (complete and f.stat().st_size == size) or time.time() > deadline:
                break
        run = next(r.run for r in recs if r.WhichOneof("record_type") == "run")
        summary = {}
        for r in recs:
            if r.WhichOneof("record_type") == "summary":
                summary.update({u.key: json.loads(u.value_json) for u in r.summary.update if u.key})
        found.append({"run": run, "summary": summary, "dir": f.parent})
    return found


def _finish_active_runs() -> None:
    """Training loggers are never finished by the trainer (wandb finishes them at exit); finish them here."""
    from wandb.sdk import wandb_setup

    finish = getattr(wandb_setup.singleton(), "finish_all_active_runs", None)
    if finish is not None:
        finish()


@pytest.fixture(scope="module")
def seed_group(tmp_path_factory):
    """A 2-seed group trained in one process with ``logger=wandb`` (offline), in a folder that also
    has a Hydra job's ``.hydra/`` (as ``train.py seed=0 num_seeds=2`` leaves it)."""
    from torchrl_tg.training.config import compose_config
    from torchrl_tg.training.job import run

    root = tmp_path_factory.mktemp("wandb_seeds")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("WANDB_API_KEY", raising=False)
        mp.setenv("WANDB_MODE", "offline")
        mp.setenv("WANDB_DIR", str(root))
        torch.set_num_threads(1)
        cfg = compose_config([*TINY, "num_seeds=2"])
        assert cfg.logger.group == "ppo_cartpole_s0-1"  # resolved from the group's config
        run(cfg, root / "group")
        _finish_active_runs()
    _wait_for_run_records(root / "group", seeds=(0, 1))
    (root / "group" / ".hydra").mkdir()
    return root / "group"


def _wait_for_run_records(group: Path, seeds, timeout: float = 60.0) -> None:
    """wandb's offline writer can still be flushing a run's file after ``finish`` returns on a busy
    machine (seen under xdist with the campaign paused): wait, bounded, until every seed's file has
    its run record, so the tests read complete files."""
    import time

    from torchrl_tg.evaluation.wandb_results import wandb_records

    deadline = time.time() + timeout
    for seed in seeds:
        run_id = json.loads((group / f"s{seed}" / "wandb_run.json").read_text())["id"]
        while time.time() < deadline:
            files = sorted((group / f"s{seed}").rglob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))
            try:
                if files and any(r.WhichOneof("record_type") == "run" for r in wandb_records(files[0])):
                    break
            except Exception:  # noqa: BLE001  (a file still being written)
                pass
            time.sleep(0.5)


def test_default_group_single_run_seed_group_and_override():
    from torchrl_tg.training.config import compose_config, validate_config

    cfg = compose_config(TINY)
    validate_config(cfg)
    assert cfg.logger.group is None and cfg.logger.job_type == "train"  # a single run needs no group
    cfg.seed, cfg.num_seeds = 3, 4  # the default is resolved from the config it is read in
    assert cfg.logger.group == "ppo_cartpole_s3-6"
    cfg.run_name = "abc"  # the seeds are abc_s3, ..., abc_s6
    assert cfg.logger.group == "abc"
    cfg = compose_config([*TINY, "num_seeds=2", "logger.group=mine", "logger.job_type=tune"])
    assert (cfg.logger.group, cfg.logger.job_type) == ("mine", "tune")
    assert compose_config([*TINY, "num_seeds=2", "logger.group=null"]).logger.group is None


def test_default_group_of_a_hydra_multirun_job_is_the_sweep_folder():
    """Inside a job of a Hydra multirun (every job of one sweep) the group is the sweep's folder."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import open_dict

    from torchrl_tg.training.config import compose_config, default_wandb_group

    cfg = compose_config([*TINY, "hydra.sweep.dir=multirun/day/time"], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.mode = RunMode.MULTIRUN
    hydra = HydraConfig.instance()
    previous = hydra.cfg
    try:
        hydra.set_config(cfg)
        assert default_wandb_group(cfg) == "multirun/day/time"
        for num_seeds in (1, 3):  # a seed group inside a sweep: the sweep's group too
            assert compose_config([*TINY, f"num_seeds={num_seeds}"]).logger.group == "multirun/day/time"
        single = compose_config([*TINY, "hydra.run.dir=outputs/day/time_run"], return_hydra_config=True)
        with open_dict(single):
            single.hydra.mode = RunMode.RUN
        hydra.set_config(single)
        assert default_wandb_group({"num_seeds": 1}) is None
        assert default_wandb_group({"num_seeds": 2, "seed": 0}) == "outputs/day/time_run"  # the run folder
    finally:
        hydra.cfg = previous


def test_seed_group_shares_the_group_and_stores_each_run_id(seed_group):
    ids = []
    for seed in (0, 1):
        info = json.loads((seed_group / f"s{seed}" / "wandb_run.json").read_text())
        assert (info["group"], info["job_type"], info["project"], info["mode"]) == (
            "ppo_cartpole_s0-1", "train", "torchrl_tg", "offline")
        assert info["name"] == f"ppo_cartpole_gaussian0.01_s{seed}"  # config.default_run_name
        (found,) = offline_runs(seed_group / f"s{seed}", info["id"])  # the offline run in the seed folder
        assert found["run"].run_id == info["id"]
        assert (found["run"].run_group, found["run"].job_type) == ("ppo_cartpole_s0-1", "train")
        ids.append(info["id"])
    assert ids[0] != ids[1]  # one wandb run per seed, not the first seed's run handed to both


def test_training_curves_are_read_from_the_wandb_files(seed_group):
    """No CSV log with logger=wandb: the curves figure reads ``eval/return_mean`` over ``eval/step``
    (frames) from the run's offline wandb files."""
    from torchrl_tg.evaluation.figures import run_curve

    for seed in (0, 1):
        ((frames, value),) = run_curve(seed_group / f"s{seed}")
        summary = json.loads((seed_group / f"s{seed}" / "summary.json").read_text())
        assert frames == 128 and value == pytest.approx(summary["final_eval"]["return_mean"])


def test_evaluation_attaches_results_to_the_training_runs(seed_group, tmp_path, monkeypatch, capsys):
    from torchrl_tg.evaluation.cli import main

    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    assert main([str(seed_group), "--out", str(tmp_path / "eval"), "--episodes", "2", "--noise", "gaussian",
                 "--std", "0.01", "--reps", "50", "--no-figures", "--wandb"]) == 0
    err = capsys.readouterr().err
    assert "0 problem(s)" in err and "attached to 2 run(s), 1 group evaluation run(s)" in err
    with (tmp_path / "eval" / "episodes.csv").open() as f:
        rows = [r for r in __import__("csv").DictReader(f)]
    for seed in (0, 1):
        info = json.loads((seed_group / f"s{seed}" / "wandb_run.json").read_text())
        (found,) = offline_runs(tmp_path / "eval" / "wandb", info["id"])  # the same id, resumed
        assert found["run"].resume and found["run"].run_group == "ppo_cartpole_s0-1"
        mine = [float(r["return"]) for r in rows if r["run"].endswith(f"s{seed}")]
        assert found["summary"]["robustness/gaussian_std0.01/return_mean"] == pytest.approx(sum(mine) / 2)
        assert found["summary"]["robustness/gaussian_std0.01/episodes"] == 2
        assert list((found["dir"] / "files").rglob("*")), "artifact files staged"
    group_runs = [f for f in (tmp_path / "eval" / "wandb").glob("offline-run-*")
                  if not any(f.name.endswith(json.loads((seed_group / s / "wandb_run.json").read_text())["id"])
                             for s in ("s0", "s1"))]
    (group_run,) = group_runs
    run = offline_runs(group_run.parent, group_run.name.rsplit("-", 1)[1])[0]["run"]
    assert (run.run_group, run.job_type) == ("ppo_cartpole_s0-1", "evaluation")


def test_runs_without_a_wandb_run_are_reported(tmp_path):
    from torchrl_tg.evaluation.wandb_results import attach_results

    (tmp_path / "csv_run").mkdir()
    report = attach_results([{"run": str(tmp_path / "csv_run"), "condition": "c", "return": "1", "env": "E"}],
                            out=tmp_path / "eval")
    assert report["attached"] == [] and len(report["problems"]) == 1
    assert "no wandb_run.json (not trained with logger=wandb)" in report["problems"][0]
    with pytest.raises(ValueError, match="mode"):
        attach_results([], out=tmp_path, mode="dryrun")


def test_a_continued_run_continues_its_wandb_run(tmp_path, monkeypatch):
    """A folder with a checkpoint (whatever stopped the run: a signal, SIGKILL) continues its wandb run."""
    from omegaconf import OmegaConf

    from torchrl_tg.run_folder import RunFolder
    from torchrl_tg.training import factories

    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    cfg = OmegaConf.create({"backend": "wandb", "project": "torchrl_tg", "mode": "offline", "group": "g",
                            "job_type": "train"})
    first = factories.make_logger(cfg, run_name="r", log_dir=str(tmp_path / "r"))
    first.experiment.finish()
    ckpt = RunFolder(tmp_path / "r").checkpoint
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"")  # a checkpoint there, no PREEMPTED marker (a SIGKILL)
    again = factories.make_logger(cfg, run_name="r", log_dir=str(tmp_path / "r"))
    again.experiment.finish()
    assert again.experiment.id == first.experiment.id
    assert factories.read_wandb_run(tmp_path / "r")["id"] == first.experiment.id
    ckpt.unlink()  # no checkpoint: a new run in that folder, a new wandb run
    fresh = factories.make_logger(cfg, run_name="r", log_dir=str(tmp_path / "r"))
    fresh.experiment.finish()
    assert fresh.experiment.id != first.experiment.id


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_joblib_launcher") is None,
                    reason="hydra-joblib-launcher not installed")
def test_every_job_of_a_joblib_sweep_shares_the_sweep_group(tmp_path):
    """``train.py -m hydra/launcher=joblib ... logger=wandb``: both jobs record the sweep folder as group."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(root / "train.py"), "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
           "algo=ppo,tg_ppo", *TINY]
    env = {k: v for k, v in os.environ.items() if k != "WANDB_API_KEY"}
    env.update(OMP_NUM_THREADS="1", WANDB_MODE="offline", WANDB_DIR=str(tmp_path))
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    (sweep,) = (tmp_path / "multirun").glob("*/*")  # multirun/<date>/<time>, the default sweep folder
    infos = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/wandb_run.json"))]
    assert len(infos) == 2 and len({i["id"] for i in infos}) == 2
    assert {i["group"] for i in infos} == {str(sweep.relative_to(tmp_path))}


def test_online_mode_without_credentials_is_refused_not_prompted(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from torchrl_tg.training.config import ConfigError
    from torchrl_tg.training.factories import make_logger, wandb_credentials_available

    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_BASE_URL", raising=False)
    monkeypatch.setenv("NETRC", str(tmp_path / "no_netrc"))
    assert not wandb_credentials_available()
    cfg = OmegaConf.create({"backend": "wandb", "mode": "online", "project": "p", "group": None,
                            "job_type": "train"})
    with pytest.raises(ConfigError, match="logger.mode=online"):
        make_logger(cfg, run_name="r", log_dir=str(tmp_path))
    netrc_file = tmp_path / "netrc"
    netrc_file.write_text("machine api.wandb.ai\n  login user\n  password " + "k" * 40 + "\n")
    netrc_file.chmod(0o600)
    monkeypatch.setenv("NETRC", str(netrc_file))
    assert wandb_credentials_available()
    monkeypatch.setenv("NETRC", str(tmp_path / "no_netrc"))
    monkeypatch.setenv("WANDB_API_KEY", "k" * 40)
    assert wandb_credentials_available()
