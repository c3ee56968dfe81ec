"""Train PPO / AC / PG, with or without the transition adversary (TG-PPO, TG-AC, TG-PG).

    python train.py                                   # PPO on Hopper-v5 (CleanRL defaults)
    python train.py algo=tg_ppo env=hopper            # TG-PPO (thesis Algorithm 3) = algo=ppo adversary=tg
    python train.py algo=ppo env.noise.distribution=uniform     # DR-U PPO baseline
    python train.py -m algo=ppo,tg_ppo seed=0,1,2      # a Hydra multirun sweep
    python train.py resume=outputs/<date>/<run>       # continue a run with its stored config

A thin Hydra entry point over :func:`torchrl_tg.training.job.run`: compose, validate, build,
train, print where the outputs went.
"""

from __future__ import annotations

import os
import warnings

import hydra
from omegaconf import DictConfig

from torchrl_tg.training.checkpoint import CheckpointError, config_for_resume
from torchrl_tg.training.config import ConfigError, register_configs
from torchrl_tg.training.job import run
from torchrl_tg.training.trainer import NonFiniteError

register_configs()


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    hydra_cfg = HydraConfig.get()
    output_dir = hydra_cfg.runtime.output_dir
    try:
        if cfg.resume is not None:  # the stored config, plus what this command line overrides
            cfg = config_for_resume(cfg, list(hydra_cfg.overrides.task))
        summary = run(cfg, output_dir)  # a group (num_seeds > 1): one folder per seed
    except ConfigError as err:
        raise SystemExit(f"config error: {err}") from None
    except (CheckpointError, NonFiniteError) as err:
        raise SystemExit(str(err)) from None
    print(f"{summary['status']}: {summary['frames']} frames; outputs in {output_dir}")
    if summary["status"] == "preempted":
        print("  checkpoint written; run the same command again (or resume=<this dir>) to continue")
    else:
        print(f"  summary: {os.path.join(output_dir, 'summary.json')}")
    if cfg.logger.backend != "none":
        print(f"  logs:    {os.path.join(output_dir, 'logs')}")


if __name__ == "__main__":
    main()
