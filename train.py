"""Train PPO / AC / PG and their transition-gradient variants (TG-PPO, TG-AC, TG-PG).

    python train.py                                   # PPO on Hopper-v5 (CleanRL defaults)
    python train.py algo=tg_ppo env=hopper            # TG-PPO (thesis Algorithm 3)
    python train.py algo=ppo env.noise.distribution=uniform     # DR-U PPO baseline
    python train.py -m algo=ppo,tg_ppo seed=0,1,2      # a Hydra multirun sweep
    python train.py resume=outputs/<date>/<run>       # continue a run exactly

The graph is built by the factories in ``torchrl_tg.training`` in the order
env -> models -> collector -> loss (+ value estimator) -> optimisers -> logger; the loop below is
collect -> (normalise rewards) -> value estimation -> epochs of minibatch updates (agent, then
adversary) -> normaliser update -> log / evaluate / checkpoint. Outputs go to Hydra's run
directory: ``logs/`` (CSV or wandb), ``checkpoints/last.pt`` and ``summary.json``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_tg.training.checkpoint import CheckpointError
from torchrl_tg.training.config import ConfigError, register_configs, validate_config

register_configs()


def _log(logger, metrics: dict[str, float], step: int) -> None:
    if logger is None:
        return
    for k, v in metrics.items():
        if v is not None and math.isfinite(float(v)):
            logger.log_scalar(k, float(v), step=step)


def run(cfg: DictConfig, output_dir: str | os.PathLike) -> dict[str, Any]:
    """Trains one run described by ``cfg`` and writes its outputs under ``output_dir``.

    Returns the summary that is also written to ``<output_dir>/summary.json``.
    """
    validate_config(cfg)  # clear errors naming the field, before any env is built
    from torchrl import timeit
    from tqdm import tqdm

    from torchrl_tg.training import checkpoint as ckpt
    from torchrl_tg.training.evaluation import evaluate_policy
    from torchrl_tg.training.factories import (
        make_collector,
        make_env,
        make_fused_objective,
        make_logger,
        make_loss,
        make_models,
        make_optimizers,
    )

    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda requested but torch.cuda.is_available() is False")
    algo, adv_cfg, col = cfg.algo, cfg.adversary, cfg.collector
    run_name = cfg.run_name or f"{algo.name}_{cfg.env.name}_s{cfg.seed}"

    payload = None
    if cfg.resume is not None:
        payload = ckpt.load_checkpoint(cfg.resume, config=plain_cfg)

    # ---- graph
    proof_env = make_env(cfg.env, seed=cfg.seed)
    n_envs = col.num_envs * col.num_workers
    models = make_models(algo, adv_cfg, cfg.env, proof_env, device=device,
                         env_batch_shape=(n_envs,) if n_envs > 1 else ())
    proof_env.close()
    loss = make_loss(algo, adv_cfg, models)
    fused = make_fused_objective(algo, adv_cfg, models) if algo.fused_update else None
    optimizers = make_optimizers(cfg.optim, adv_cfg, models)
    frames, iteration = 0, 0
    if payload is not None:
        models.load_state_dict(payload["models"])
        for k, opt in optimizers.items():
            opt.load_state_dict(payload["optimizers"][k])
        frames, iteration = payload["frames"], payload["iteration"]
    adversarial = models.adversary is not None and adv_cfg.collection == "adversarial"
    noise_source = models.adversary.noise_source() if adversarial else None
    collector = make_collector(
        col, cfg.env, models.actor, seed=cfg.seed, total_frames=col.total_frames - frames,
        device=device, noise_source=noise_source,
    )
    if payload is not None:
        ckpt.restore_collector_state(collector, payload)
        torch.set_rng_state(payload["torch_rng"])
    eval_env = make_env(cfg.env, seed=cfg.seed + 10_000)  # always the nominal training noise
    logger = make_logger(cfg.logger, run_name=run_name, log_dir=str(output_dir), config=plain_cfg)

    agent_params = [p for g in optimizers["agent"].param_groups for p in g["params"]]
    # plain Python values for the minibatch loop: an OmegaConf attribute read costs ~90 us
    max_grad_norm = cfg.optim.max_grad_norm
    tg = "adversary" in optimizers
    extra_adversary_steps = adv_cfg.steps_per_round - 1 if tg else 0
    adversary_every = adv_cfg.update_every if tg else 1
    num_batches = col.total_frames // col.frames_per_batch
    minibatch = col.frames_per_batch // algo.num_minibatches
    stop_at = cfg.stop_after_frames or col.total_frames
    next_eval = (frames // cfg.eval.interval + 1) * cfg.eval.interval
    next_ckpt = (frames // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
    last_eval: dict[str, float] = {}
    recent_returns: list[float] = []
    ckpt_path = output_dir / "checkpoints" / "last.pt"

    def save() -> None:
        ckpt.save_checkpoint(
            ckpt_path, config=plain_cfg, models_state=models.state_dict(), optimizers=optimizers,
            frames=frames, iteration=iteration, collector=collector,
        )

    bar = tqdm(total=col.total_frames, initial=frames, unit="frames", dynamic_ncols=True,
               disable=not cfg.logger.progress_bar, file=sys.stdout)
    timeit.erase()
    data_iter = iter(collector)
    while frames < min(stop_at, col.total_frames):
        with timeit("collect"):
            batch = next(data_iter).to(device)  # a no-op unless collection ran on another device
        frames += batch.numel()
        iteration += 1
        metrics: dict[str, float] = {}
        done = batch["next", "done"]
        if done.any():
            finished = batch["next", "episode_reward"][done]
            recent_returns = (recent_returns + finished.tolist())[-100:]
            metrics["train/episode_return"] = float(finished.mean())
            metrics["train/episode_length"] = float(batch["next", "step_count"][done].float().mean())

        with timeit("update"):
            if cfg.optim.anneal_lr:
                frac = 1.0 - (iteration - 1) / num_batches
                for g in optimizers["agent"].param_groups:
                    g["lr"] = frac * cfg.optim.lr
            if models.reward_scaler is not None:
                batch["next", "reward"] = models.reward_scaler.scale(batch["next", "reward"], done)
            with torch.no_grad():
                loss.value_estimator(batch)
            flat = batch.reshape(-1)
            data = fused.gather(flat) if fused is not None else None
            sums: dict[str, list[float]] = {}  # metric -> [total, count]
            n_updates = 0
            for _ in range(algo.num_epochs):
                perm = torch.randperm(flat.numel(), device=flat.device)
                for start in range(0, flat.numel(), minibatch):
                    idx = perm[start : start + minibatch]
                    adversary_turn = tg and n_updates % adversary_every == 0
                    if fused is not None:
                        out = dict(fused(data, idx, with_adversary=adversary_turn))
                    else:
                        out = dict(loss(flat[idx]).items())
                        if not adversary_turn:
                            out.pop("loss_adversary", None)
                    for opt in optimizers.values():
                        opt.zero_grad(set_to_none=True)
                    # one backward for both players: their graphs are disjoint (tests/test_tg_loss.py)
                    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
                    if max_grad_norm is not None:
                        torch.nn.utils.clip_grad_norm_(agent_params, max_grad_norm, foreach=True)
                    optimizers["agent"].step()
                    if adversary_turn:
                        optimizers["adversary"].step()
                        for _extra in range(extra_adversary_steps):
                            optimizers["adversary"].zero_grad(set_to_none=True)
                            step = fused.adversary_loss(data, idx) if fused is not None else loss.loss_adversary(flat[idx])
                            step["loss_adversary"].backward()
                            optimizers["adversary"].step()
                    n_updates += 1
                    for k, v in out.items():
                        if v.numel() == 1:
                            acc = sums.setdefault(k, [0.0, 0])
                            acc[0] += float(v.detach())
                            acc[1] += 1
            if algo.normalize_observations:
                models.normalizer.update(batch["observation"].reshape(-1, batch["observation"].shape[-1]))
        collector.update_policy_weights_()

        for k, (total, count) in sums.items():
            prefix = "adversary/" if k in ADVERSARY_METRICS else "train/"
            metrics[prefix + (k if k != "loss_adversary" else "loss")] = total / count
        metrics["train/lr"] = optimizers["agent"].param_groups[0]["lr"]
        times = timeit.todict(percall=False)
        metrics["time/collect"] = times.get("collect", 0.0)
        metrics["time/update"] = times.get("update", 0.0)
        metrics["time/fps"] = batch.numel() / max(times.get("collect", 0.0) + times.get("update", 0.0), 1e-9)
        timeit.erase()

        if frames >= next_eval or frames >= min(stop_at, col.total_frames):
            with timeit("eval"):
                last_eval = evaluate_policy(eval_env, models.actor, episodes=cfg.eval.episodes,
                                            max_steps=cfg.eval.max_steps)
            metrics.update({f"eval/{k}": v for k, v in last_eval.items()})
            next_eval += cfg.eval.interval
        if iteration % cfg.logger.log_interval == 0:
            _log(logger, metrics, frames)
        if frames >= next_ckpt:
            save()
            next_ckpt += cfg.checkpoint_interval
        bar.update(batch.numel())
        bar.set_postfix(fps=f"{metrics['time/fps']:.0f}",
                        ret=f"{(sum(recent_returns) / len(recent_returns)) if recent_returns else float('nan'):.1f}")
    bar.close()
    save()
    collector.shutdown()
    eval_env.close()

    summary = {
        "config": plain_cfg,
        "frames": frames,
        "iterations": iteration,
        "final_eval": last_eval,
        "train_return_last100": (sum(recent_returns) / len(recent_returns)) if recent_returns else None,
        "checkpoint": str(ckpt_path),
        "output_dir": str(output_dir),
    }
    (output_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


#: loss-module outputs logged under ``adversary/`` rather than ``train/``.
ADVERSARY_METRICS = {"loss_adversary", "kl", "ratio_mean", "ratio_max", "ess"}


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    output_dir = HydraConfig.get().runtime.output_dir
    try:
        summary = run(cfg, output_dir)
    except ConfigError as err:
        raise SystemExit(f"config error: {err}") from None
    except CheckpointError as err:
        raise SystemExit(str(err)) from None
    print(f"done: {summary['frames']} frames; outputs in {output_dir}")
    print(f"  summary: {os.path.join(output_dir, 'summary.json')}")
    if cfg.logger.backend != "none":
        print(f"  logs:    {os.path.join(output_dir, 'logs')}")


if __name__ == "__main__":
    main()
