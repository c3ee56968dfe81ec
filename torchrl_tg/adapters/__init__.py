"""torchrl_tg inside TorchRL's own machinery: the top layer of the package, which nothing else imports.

- :mod:`torchrl_tg.adapters.torchrl_trainers`: TG losses inside TorchRL's trainers
  (:mod:`torchrl.trainers`): ``TGValueEstimatorHook``, ``TwoPlayerOptimizationStepper``,
  ``make_tg_ppo_trainer``.
- :mod:`torchrl_tg.adapters.torchrl_configs`: nodes for TorchRL's Hydra config registry
  (:mod:`torchrl.trainers.algorithms.configs`); importing it registers them.

This package's own training loop and configs are :mod:`torchrl_tg.training` and ``conf/``; these
adapters are for programs built from TorchRL's parts instead (``docs/compose.md``). Nothing is
imported here, so using one adapter does not load the other (nor TorchRL's config registry).
"""
