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


def from_config(cfg: Any, output_dir: str | os.PathLike, *, payload: dict | None = None,
                keep_previous: bool = False) -> tuple[Trainer, Any]:
    """Builds the :class:`Trainer` of a Hydra training config, with its hooks, and the run's models.

    The graph is built in the order env -> models -> loss (+ fused objective) -> optimisers ->
    (checkpoint restored) -> collector -> evaluation env -> logger, which fixes the order of the
    random draws (so a seed gives the same numbers as every earlier version of this loop).

    Args:
        cfg: a validated training config (:func:`~torchrl_tg.training.config.compose_config`).
        output_dir: where logs and checkpoints go.

    Keyword Args:
        payload: a loaded checkpoint to resume from (:func:`~torchrl_tg.training.checkpoint.load_checkpoint`).
        keep_previous: keep the checkpoint each save replaces as ``checkpoints/previous.pt`` (a seed
            group's members, see :func:`build_group`).

    Returns:
        ``(trainer, models)``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.config import ConfigError, default_run_name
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
    run_name = cfg.run_name or default_run_name(cfg)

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
    budget_extensions = list((payload or {}).get("extra", {}).get("budget_extensions", []))
    evaluation = EvaluationHook(
        eval_env, models.actor, interval=cfg.eval.interval, episodes=cfg.eval.episodes,
        max_steps=cfg.eval.max_steps, frames=frames)
    if payload is not None and "evaluation" in payload.get("extra", {}):
        evaluation.load_state_dict(payload["extra"]["evaluation"])

    saved_at = [frames if payload is not None else None]  # the frames of checkpoints/last.pt

    def save(t: Trainer) -> None:
        extra = {"evaluation": evaluation.state_dict(), "budget_extensions": budget_extensions}
        if kl_budget:
            extra["beta"] = float(loss.beta)
        if keep_previous and saved_at[0] != t.frames:  # previous.pt: always an earlier frame count
            ckpt.commit_history(ckpt_path, folder.previous_checkpoint)
        saved_at[0] = t.frames
        ckpt.save_checkpoint(
            ckpt_path, config=plain_cfg, models_state=models.state_dict(), optimizers=t.optimizers,
            frames=t.frames, iteration=t.iteration, collector=t.collector, extra=extra,
        )
        if cfg.get("keep_checkpoints", False):  # the policy along training (torchrl_tg.evaluation.runs)
            r = t.recent_returns
            kept = folder.history_checkpoint(t.frames)
            ckpt.save_atomic({"format_version": ckpt.FORMAT_VERSION, "config": plain_cfg, "models": models.state_dict(),
                              "frames": int(t.frames), "iteration": int(t.iteration),
                              "extra": {"train_return_last100": (sum(r) / len(r)) if r else None}}, kept)

    trainer.save_fn = save
    trainer.checkpoint_path = ckpt_path
    trainer.budget_extensions = budget_extensions
    trainer.register_op("add_metrics", evaluation)
    if logger is not None:
        trainer.register_op("log", LoggerHook(logger, interval=cfg.logger.log_interval))
    if tg:
        _register_adversary_hooks(trainer, cfg, models, loss)
    trainer.register_op("after_batch", CheckpointHook(cfg.checkpoint_interval, frames=frames))
    trainer.register_op("after_batch", ProgressBarHook(col.total_frames, initial=frames,
                                                      disable=not cfg.logger.progress_bar))
    return trainer, models


def _adversary_noise_source(models: Any):
    """The adversary as the collector's noise source; the step's observation is normalised once
    (the actor's ``observation_normalized``) when actor and adversary share their normalizer."""
    shared = models.normalizer is not None and models.adversary.normalizer is models.normalizer
    return models.adversary.noise_source(normalized_observation_key="observation_normalized" if shared else None)


def _register_adversary_hooks(trainer: Trainer, cfg: Any, models: Any, loss: torch.nn.Module) -> None:
    """The KL budget (``adversary.kl_target``: a ``after_minibatch`` dual-ascent controller on
    ``loss.beta``) and the ``adversary/`` size diagnostics with the low-ESS warning."""
    from torchrl_tg.objectives.kl_budget import KLBudgetController, kl_budget_target
    from torchrl_tg.training.adversary_hooks import AdversaryDiagnosticsHook

    adv_cfg = cfg.adversary
    if adv_cfg.kl_target is not None:
        target = kl_budget_target(adv_cfg.kl_target, per_dim=adv_cfg.kl_per_dim,
                                  velocity_dim=models.adversary.velocity_dim)
        trainer.register_op("after_minibatch", KLBudgetController(
            loss.beta, kl_target=target, lr=adv_cfg.kl_lr, beta_min=adv_cfg.beta_min, beta_max=adv_cfg.beta_max))
    estimator = loss.value_estimator
    AdversaryDiagnosticsHook(
        models.adversary, beta=loss.beta, gamma=float(estimator.gamma),
        lmbda=1.0 if getattr(estimator, "monte_carlo", False) else float(estimator.lmbda),
        ratio_clip=adv_cfg.ratio_clip, collection=adv_cfg.collection, ess_warning=adv_cfg.ess_warning,
    ).register(trainer)


def build_group(cfg: Any, output_dir: str | os.PathLike) -> tuple[Trainer, list[dict], list[Path]]:
    """The group Trainer of ``cfg`` (``num_seeds > 1``), its seeds continued from one frame count.

    Each seed's Trainer is :func:`from_config`'s for that seed's single-run config, in its folder
    ``<output_dir>/s<seed>/``. A seed folder's checkpoint continues that seed (else ``cfg.resume``'s
    seed folder, a group branched into this one). The members are checkpointed one after the
    other, so a kill between two of them leaves seeds one checkpoint apart: the seeds ahead go back
    to their ``checkpoints/previous.pt`` (kept by every member's save), and if some seed has no
    checkpoint yet, every seed starts afresh. Each seed's CSV logs are cut back to the frame it
    continues from.

    Returns:
        ``(group, plain_configs, seed_dirs)``.
    """
    from omegaconf import OmegaConf

    from torchrl_tg.collectors.seeds import SeedRNG
    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.seeds import group_trainer, seed_config, seed_list

    group_folder = RunFolder(output_dir)
    seeds = seed_list(cfg)
    cfgs = {seed: seed_config(cfg, seed) for seed in seeds}
    plains = {seed: OmegaConf.to_container(cfgs[seed], resolve=True) for seed in seeds}
    sources: dict[int, Path | None] = {}
    for seed in seeds:
        folder = group_folder.seed(seed)
        if folder.checkpoint.is_file():
            sources[seed] = folder.checkpoint
        elif cfg.resume is not None:
            sources[seed] = RunFolder(cfg.resume).seed(seed).checkpoint
        else:
            sources[seed] = None
    payloads: dict[int, dict | None] = {}
    if all(src is not None for src in sources.values()):
        payloads = {seed: ckpt.load_checkpoint(sources[seed], config=plains[seed]) for seed in seeds}
        common = min(p["frames"] for p in payloads.values())
        for seed in seeds:
            if payloads[seed]["frames"] > common:  # checkpointed after the kill's victim: one back
                previous = RunFolder.of_checkpoint(sources[seed]).previous_checkpoint
                back = ckpt.load_checkpoint(previous, config=plains[seed]) if previous.is_file() else None
                if back is None or back["frames"] != common:
                    raise ckpt.CheckpointError(
                        f"resume: the seeds of {str(group_folder.path)!r} stopped at different frames "
                        f"({ {s: p['frames'] for s, p in payloads.items()} }) and seed {seed} has no "
                        f"checkpoint at {common} frames")
                payloads[seed] = back
    trainers, states, dirs = [], [], []
    for seed in seeds:
        folder = group_folder.seed(seed)
        payload = payloads.get(seed)
        if folder.path.is_dir():
            ckpt.truncate_logs(folder.logs, payload["frames"] if payload is not None else 0)
        folder.path.mkdir(parents=True, exist_ok=True)
        trainer, _models = from_config(cfgs[seed], folder.path, payload=payload, keep_previous=True)
        states.append(torch.get_rng_state())  # where the single run's training starts drawing
        trainer.preempt_fn = _preemption_marker(folder)
        trainers.append(trainer)
        dirs.append(folder.path)
    return group_trainer(trainers, SeedRNG(states)), [plains[s] for s in seeds], dirs


def _preemption_marker(folder: RunFolder):
    """The ``preempt_fn`` that writes ``folder``'s ``PREEMPTED`` marker (signal and frames)."""
    def write(t: Trainer) -> None:
        folder.preempted.write_text(json.dumps({"signal": int(t.stop_signal), "frames": t.frames}))

    return write
