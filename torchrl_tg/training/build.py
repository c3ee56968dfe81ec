"""Builds the training graph of a Hydra config: a single run's :class:`Trainer`, or a seed group's.

:func:`from_config` composes the factories (:mod:`torchrl_tg.training.factories`) in a fixed order
(env -> models -> loss -> optimisers -> checkpoint -> collector -> evaluation env -> logger, so a
seed draws the same numbers as every earlier version of the loop) and registers the hooks.
:func:`build_group` builds each seed's Trainer exactly as a single run's and joins them into one
group Trainer (:func:`~torchrl_tg.training.seeds.group_trainer`). :mod:`torchrl_tg.training.job`
runs what these build.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from torchrl_tg.run_folder import RunFolder
from torchrl_tg.training.trainer import FusedUpdater, PlayerSchedule, Trainer


def from_config(cfg: Any, output_dir: str | os.PathLike, *, payload: dict | None = None) -> tuple[Trainer, Any]:
    """Builds the :class:`Trainer` of a Hydra training config, with its hooks, and the run's models.

    The graph is built in the order env -> models -> loss (+ fused objective) -> optimisers ->
    (checkpoint restored) -> collector -> evaluation env -> logger, which fixes the order of the
    random draws (so a seed gives the same numbers as every earlier version of this loop).

    Args:
        cfg: a validated training config (:func:`~torchrl_tg.training.config.compose_config`).
        output_dir: where logs and checkpoints go.

    Keyword Args:
        payload: a loaded checkpoint to resume from (:func:`~torchrl_tg.training.checkpoint.load_checkpoint`).

    Returns:
        ``(trainer, models)``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.config import ConfigError, method_label
    from torchrl_tg.training.factories import (
        make_collector,
        make_env,
        make_fused_objective,
        make_logger,
        make_loss,
        make_models,
        make_optimizers,
    )
    from torchrl_tg.training.hooks import (
        CheckpointHook,
        EvaluationHook,
        LoggerHook,
        ProgressBarHook,
    )

    output_dir = Path(output_dir)
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda requested but torch.cuda.is_available() is False")
    algo, adv_cfg, col = cfg.algo, cfg.adversary, cfg.collector
    run_name = cfg.run_name or f"{method_label(cfg)}_{cfg.env.name}_s{cfg.seed}"

    proof_env = make_env(cfg.env, seed=cfg.seed)
    n_envs = col.num_envs * col.num_workers
    models = make_models(algo, adv_cfg, cfg.env, proof_env, device=device,
                         env_batch_shape=(n_envs,) if n_envs > 1 else ())
    proof_env.close()
    loss = make_loss(algo, adv_cfg, models)
    # built on the trainer's own loss, so its beta buffer (the KL budget) reaches the fused path
    updater = FusedUpdater(make_fused_objective(algo, adv_cfg, models, loss=loss)) if algo.fused_update else None
    optimizers = make_optimizers(cfg.optim, adv_cfg, models)
    tg = models.adversary is not None
    frames, iteration = 0, 0
    if payload is not None:
        if tg and adv_cfg.kl_target is not None and "beta" in payload.get("extra", {}):
            loss.beta.copy_(torch.as_tensor(payload["extra"]["beta"], dtype=loss.beta.dtype))
        models.load_state_dict(payload["models"])
        for k, opt in optimizers.items():
            opt.load_state_dict(payload["optimizers"][k])
        frames, iteration = payload["frames"], payload["iteration"]
    adversarial = models.adversary is not None and adv_cfg.collection == "adversarial"
    collector = make_collector(
        col, cfg.env, models.actor, seed=cfg.seed, total_frames=col.total_frames - frames, device=device,
        noise_source=_adversary_noise_source(models) if adversarial else None,
    )
    if payload is not None:
        ckpt.restore_collector_state(collector, payload)
        torch.set_rng_state(payload["torch_rng"])
    eval_env = make_env(cfg.env, seed=cfg.seed + 10_000)  # always the nominal training noise
    logger = make_logger(cfg.logger, run_name=run_name, log_dir=str(output_dir), config=plain_cfg)

    num_batches = col.total_frames // col.frames_per_batch
    base_lr = cfg.optim.lr
    trainer = Trainer(
        collector, loss, optimizers,
        total_frames=col.total_frames,
        num_epochs=algo.num_epochs,
        minibatch_size=col.frames_per_batch // algo.num_minibatches,
        updater=updater,
        schedule=PlayerSchedule(adversary=models.adversary is not None, update_every=adv_cfg.update_every,
                                steps_per_round=adv_cfg.steps_per_round),
        reward_scaler=models.reward_scaler,
        observation_normalizer=models.normalizer if algo.normalize_observations else None,
        max_grad_norm=cfg.optim.max_grad_norm,
        lr_schedule=(lambda it: (1.0 - (it - 1) / num_batches) * base_lr) if cfg.optim.anneal_lr else None,
        frames=frames, iteration=iteration,
        stop_after_frames=cfg.stop_after_frames,
        device=device,
        refresh_estimates=adv_cfg.estimate_refresh if tg else "batch",
        alternation=adv_cfg.alternation if tg else "simultaneous",
    )
    folder = RunFolder(output_dir)
    ckpt_path = folder.checkpoint
    kl_budget = tg and adv_cfg.kl_target is not None

    def save(t: Trainer) -> None:
        ckpt.save_checkpoint(
            ckpt_path, config=plain_cfg, models_state=models.state_dict(), optimizers=t.optimizers,
            frames=t.frames, iteration=t.iteration, collector=t.collector,
            **({"extra": {"beta": float(loss.beta)}} if kl_budget else {}),
        )
        if cfg.get("keep_checkpoints", False):  # the policy along training (torchrl_tg.evaluation.runs)
            r = t.recent_returns
            kept = folder.history_checkpoint(t.frames)
            kept.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"format_version": ckpt.FORMAT_VERSION, "config": plain_cfg, "models": models.state_dict(),
                        "frames": int(t.frames), "iteration": int(t.iteration),
                        "extra": {"train_return_last100": (sum(r) / len(r)) if r else None}}, kept)

    trainer.save_fn = save
    trainer.checkpoint_path = ckpt_path
    trainer.register_op("pre_steps_log", EvaluationHook(
        eval_env, models.actor, interval=cfg.eval.interval, episodes=cfg.eval.episodes,
        max_steps=cfg.eval.max_steps, frames=frames))
    if logger is not None:
        trainer.register_op("post_steps_log", LoggerHook(logger, interval=cfg.logger.log_interval))
    if tg:
        _register_adversary_hooks(trainer, cfg, models, loss)
    trainer.register_op("post_steps", CheckpointHook(cfg.checkpoint_interval, frames=frames))
    trainer.register_op("post_steps", ProgressBarHook(col.total_frames, initial=frames,
                                                      disable=not cfg.logger.progress_bar))
    return trainer, models


def _adversary_noise_source(models: Any):
    """The adversary as the collector's noise source; the step's observation is normalised once
    (the actor's ``observation_normalized``) when actor and adversary share their normalizer."""
    shared = models.normalizer is not None and models.adversary.normalizer is models.normalizer
    return models.adversary.noise_source(normalized_observation_key="observation_normalized" if shared else None)


def _register_adversary_hooks(trainer: Trainer, cfg: Any, models: Any, loss: torch.nn.Module) -> None:
    """The KL budget (``adversary.kl_target``: a ``post_optim`` dual-ascent controller on
    ``loss.beta``) and the ``adversary/`` size diagnostics with the low-ESS warning."""
    from torchrl_tg.objectives.kl_budget import KLBudgetController, kl_budget_target
    from torchrl_tg.training.adversary_hooks import AdversaryDiagnosticsHook

    adv_cfg = cfg.adversary
    if adv_cfg.kl_target is not None:
        target = kl_budget_target(adv_cfg.kl_target, per_dim=adv_cfg.kl_per_dim,
                                  velocity_dim=models.adversary.velocity_dim)
        trainer.register_op("post_optim", KLBudgetController(
            loss.beta, kl_target=target, lr=adv_cfg.kl_lr, beta_min=adv_cfg.beta_min, beta_max=adv_cfg.beta_max))
    estimator = loss.value_estimator
    AdversaryDiagnosticsHook(
        models.adversary, beta=loss.beta, gamma=float(estimator.gamma),
        lmbda=1.0 if getattr(estimator, "monte_carlo", False) else float(estimator.lmbda),
        ratio_clip=adv_cfg.ratio_clip, collection=adv_cfg.collection, ess_warning=adv_cfg.ess_warning,
    ).register(trainer)


def build_group(cfg: Any, output_dir: str | os.PathLike) -> tuple[Trainer, list[dict], list[Path]]:
    """The group Trainer of ``cfg`` (``num_seeds > 1``), each seed resumed where a checkpoint says.

    Each seed's Trainer is :func:`from_config`'s for that seed's single-run config, in its folder
    ``<output_dir>/s<seed>/``; ``cfg.resume`` (a group folder) or a seed's ``PREEMPTED`` marker
    resumes it.

    Returns:
        ``(group, plain_configs, seed_dirs)``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.collectors.seeds import SeedRNG
    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.seeds import group_trainer, seed_config, seed_list

    group_folder = RunFolder(output_dir)
    trainers, states, plains, dirs = [], [], [], []
    for seed in seed_list(cfg):
        cfg_s = seed_config(cfg, seed)
        folder = group_folder.seed(seed)
        folder.path.mkdir(parents=True, exist_ok=True)
        plain = OmegaConf.to_container(cfg_s, resolve=True)
        resume = None
        if cfg.resume is not None:
            resume = RunFolder(cfg.resume).seed(seed).path
        elif folder.preempted.is_file():
            resume = folder.path
        payload = ckpt.load_checkpoint(resume, config=plain) if resume is not None else None
        trainer, _models = from_config(cfg_s, folder.path, payload=payload)
        states.append(torch.get_rng_state())  # where the single run's training starts drawing
        trainer.preempt_fn = _preemption_marker(folder)
        trainers.append(trainer)
        plains.append(plain)
        dirs.append(folder.path)
    return group_trainer(trainers, SeedRNG(states)), plains, dirs


def _preemption_marker(folder: RunFolder):
    """The ``preempt_fn`` that writes ``folder``'s ``PREEMPTED`` marker (signal and frames)."""
    def write(t: Trainer) -> None:
        folder.preempted.write_text(json.dumps({"signal": int(t.stop_signal), "frames": t.frames}))

    return write
