"""Train PPO / AC / PG, with or without the transition adversary (TG-PPO, TG-AC, TG-PG).

    python train.py                                   # PPO on Hopper-v5 (CleanRL defaults)
    python train.py algo=tg_ppo env=hopper            # TG-PPO (thesis Algorithm 3) = algo=ppo adversary=tg
    python train.py algo=ppo env.noise.distribution=uniform     # DR-U PPO baseline
    python train.py -m algo=ppo,tg_ppo seed=0,1,2      # a Hydra multirun sweep
    python train.py resume=outputs/<date>/<run>       # continue a run in its folder, with its stored config
    python train.py resume=<run> collector.total_frames=2000000 extend_budget=true  # train on past the budget

A run folder is the run's identity: the same command into the same folder (``hydra.run.dir``)
continues its checkpoint, whatever stopped it, or refuses a different config; a finished run says
so. A thin Hydra entry point over :func:`torchrl_tg.training.job.run`: compose, validate, build,
train, print where the outputs went (only paths that exist).
"""

from __future__ import annotations

import warnings

import hydra
from omegaconf import DictConfig

from torchrl_tg.training import job
from torchrl_tg.training.checkpoint import CheckpointError, config_for_resume
from torchrl_tg.training.config import ConfigError, register_configs, without_same_named_schemas
from torchrl_tg.training.trainer import NonFiniteError

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    hydra_cfg = HydraConfig.get()
    output_dir = hydra_cfg.runtime.output_dir
    new = not job.holds_run(output_dir)
    try:
        if cfg.resume is not None:  # the stored config, plus what this command line overrides
            cfg = config_for_resume(cfg, list(hydra_cfg.overrides.task))
        if new:
            job.record_command(output_dir, cfg, hydra_cfg, list(hydra_cfg.overrides.task))
        summary = job.run(cfg, output_dir)  # a group (num_seeds > 1): one folder per seed
    except BaseException as err:
        if new:  # a failed start leaves no run folder behind
            job.discard_failed(output_dir, also=(f"{hydra_cfg.job.name}.log",))
        if isinstance(err, ConfigError):
            raise SystemExit(f"config error: {err}") from None
        if isinstance(err, (CheckpointError, NonFiniteError)):
            raise SystemExit(str(err)) from None
        if isinstance(err, OSError):  # a full disk, a read-only folder: one line, not a traceback
            raise SystemExit(f"I/O error: {err}") from None
        raise
    done = " (already complete: nothing to train)" if summary.get("already_complete") else ""
    print(f"{summary['status']}: {summary['frames']} frames{done}; outputs in {output_dir}")
    if summary["status"] == "preempted":
        print("  checkpoint written; run the same command again (or resume=<this dir>) to continue")
    for label, paths in job.written_outputs(output_dir).items():
        for path in paths:
            print(f"  {label + ':':9}{path}")


if __name__ == "__main__":
    # TorchRL's config registry (if something imported it) names some nodes like our files: hide them
    with without_same_named_schemas():
        main()
