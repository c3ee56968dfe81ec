"""TG-PPO from TorchRL's config system: ``python examples/torchrl_config/train.py [overrides]``.

Importing :mod:`torchrl_tg.adapters.torchrl_configs` registers the package's nodes next to TorchRL's; the YAML in
this folder composes them the way TorchRL's own PPO trainer config does. Everything else is
``hydra.utils.instantiate(cfg.trainer).train()``.
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig

import torchrl_tg.adapters.torchrl_configs  # noqa: F401  (registers transform/noisy_velocity, loss/tg_ppo, ...)


def build(cfg: DictConfig):
    """The trainer of a composed config (a TorchRL PPOTrainer)."""
    return hydra.utils.instantiate(cfg.trainer)


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.manual_seed(cfg.trainer.seed or 0)
    trainer = build(cfg)

    def report(optim_steps, average_losses):  # once per collected batch
        print({k: round(float(average_losses[k]), 4) for k in ("loss_objective", "kl", "ratio_mean")})

    trainer.register_op("post_optim_complete_log", report)
    trainer.train()


if __name__ == "__main__":
    main()
