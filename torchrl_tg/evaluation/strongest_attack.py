"""The strongest-of-attacks protocol (SA-PPO, ATLA): several attackers per agent, the worst case kept.

Per agent and KL radius, :func:`strongest_attack` trains every attacker of
:func:`~torchrl_tg.evaluation.attack.train_attackers` (two families, ``si`` one kernel for every
state and ``sd`` the state-dependent network, each with ``restarts`` seeds) as one group in one
process, moves each onto its radius (:func:`~torchrl_tg.evaluation.attack.project_to_radius`), and
evaluates the policy under each attacker: deterministic episodes whose seeds come from the
condition's name (:meth:`StrongestAttackCondition.name`) by the evaluation's episode-seed rule, so
every attacker of every agent meets the same start states and noise streams. The agent's worst case
is the lowest attacker mean (:func:`~torchrl_tg.evaluation.aggregate.strongest_of`); every
attacker's own value and KL (during the dual ascent, after training, after projection, and on a
fresh batch) is kept in ``attackers.csv``. An attacker whose training diverged (non-finite
parameters: no kernel inside the ball) is listed with ``diverged = 1`` and no return, and is not
evaluated.

Examples:
    >>> from torchrl_tg.evaluation.strongest_attack import StrongestAttackCondition
    >>> StrongestAttackCondition(0.1, 20_000).name, StrongestAttackCondition(0.1, 20_000, std=0.1).name
    ('strongest_kl0.1', 'strongest_kl0.1_std0.1')
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf

from torchrl_tg.evaluation.aggregate import write_csv
from torchrl_tg.evaluation.attack import AttackConfig, train_attackers
from torchrl_tg.evaluation.conditions import _num, episode_seed
from torchrl_tg.stats import sample_stats

ATTACKER_COLUMNS = ("run", "algorithm", "env", "seed", "condition", "family", "restart", "attacker_seed",
                    "kl_radius", "std", "attack_frames", "kl_dual", "kl_trained", "projection_scale",
                    "kl_projected", "kl_check", "kl_check_se", "check_batches", "projections", "attack_beta", "episodes",
                    "return_mean", "return_se", "diverged")
EPISODE_COLUMNS = ("run", "condition", "family", "restart", "episode", "episode_seed", "return", "length")


@dataclass(frozen=True)
class StrongestAttackCondition:
    """Every attacker of one KL radius around Gaussian noise of ``std`` (``None``: the runs' training
    std, 0.01 for a run trained without noise), ``frames`` frames each."""

    kl_radius: float
    frames: int
    std: float | None = None
    kind = "strongest_attack"

    @property
    def name(self) -> str:
        return f"strongest_kl{_num(self.kl_radius)}" + ("" if self.std is None else f"_std{_num(self.std)}")


def attack_std(run_cfg: Any, std: float | None = None) -> float:
    """The std an attacker's ball is centred on: ``std``, else the run's training std (0.01 for a run
    trained without noise: every method is attacked around the same kernel)."""
    if std is not None:
        return float(std)
    noise = run_cfg.env.noise
    return float(noise.std) if noise.distribution != "none" and float(noise.std) > 0 else 0.01


def _group_results(attackers: Sequence[Any], runs: Sequence[Any], env_cfgs: Sequence[Any], episodes: int,
                   seed_of: Callable[[int], int]) -> dict[int, list[tuple[float, int]]]:
    """Attacker index -> its episodes' ``(return, length)``, every attacker whose noise the group
    path draws stepped in one batch per (env config, ``max_steps``)."""
    from torchrl_tg.evaluation.evaluate import EPISODE_CHUNK
    from torchrl_tg.evaluation.group_episodes import run_group_episodes, supports

    blocks: dict[tuple[str, int], list[int]] = {}
    for k, a in enumerate(attackers):
        cfg = env_cfgs[a.agent]
        if supports(cfg) and not a.diverged:
            key = (OmegaConf.to_yaml(cfg), int(runs[a.agent].cfg.eval.max_steps))
            blocks.setdefault(key, []).append(k)
    out: dict[int, list[tuple[float, int]]] = {}
    for (_, max_steps), members in blocks.items():
        first = attackers[members[0]].agent
        res = run_group_episodes(env_cfgs[first], [runs[attackers[k].agent].models.actor for k in members],
                                 [range(episodes)] * len(members), seed_of, max_steps=max_steps,
                                 chunk=EPISODE_CHUNK, noise_sources=[attackers[k].noise_source() for k in members])
        for k, got in zip(members, res.episodes):
            out[k] = [got[i] for i in range(episodes)]
    return out


def strongest_attack(
    runs: Sequence[Any],
    condition: StrongestAttackCondition,
    *,
    base: AttackConfig | None = None,
    families: tuple[str, ...] = ("si", "sd"),
    restarts: int = 2,
    episodes: int = 50,
    seed: int = 12345,
    project: bool = True,
    reprojections: int = 0,
    projection_batches: int = 1,
    check_batches: int = 1,
    group: bool = True,
    out: str | Path | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Trains and evaluates every attacker of ``condition`` against each loaded run.

    Args:
        runs: :class:`~torchrl_tg.evaluation.runs.LoadedRun`\\ s, one env id and one attack std.
        condition: the radius, frames and std.

    Keyword Args:
        base: the attackers' other settings (default: gamma 1, lambda 1, beta 0.05, 1,000-frame
            batches, as the evaluation's attacker).
        families, restarts, project, reprojections, projection_batches, check_batches:
            :func:`~torchrl_tg.evaluation.attack.train_attackers`'s.
        episodes: deterministic episodes per attacker (in chunks of the evaluation's
            :data:`~torchrl_tg.evaluation.evaluate.EPISODE_CHUNK`).
        seed: the evaluation seed (the attackers' training seeds are ``seed + 7 run.seed + 1``, plus
            1000 per restart, as the evaluation's single attacker).
        group: evaluate every attacker's episodes as one batch of envs
            (:func:`~torchrl_tg.evaluation.group_episodes.run_group_episodes`, each attacker an
            "agent" with its run's actor and its own noise source; the same episodes bit for bit as
            the per-attacker loop, which ``group=False`` runs: ``tests/test_attack.py``). Attackers
            whose env configs or ``eval.max_steps`` differ go in separate batches. Default ``True``.
        out: folder for ``attackers.csv``, ``attack_episodes.csv`` and ``attackers.pt`` (the trained
            attackers: a rerun with the same settings evaluates them without training again).

    Returns:
        ``{"attackers": rows (ATTACKER_COLUMNS), "episodes": rows (EPISODE_COLUMNS),
        "train_seconds", "eval_seconds"}``.
    """
    from torchrl_tg.evaluation.evaluate import EPISODE_CHUNK, run_episodes

    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    base = base or AttackConfig(beta=0.05, gamma=1.0, lmbda=1.0, frames_per_batch=min(1_000, condition.frames),
                                minibatch=min(100, condition.frames))
    base = AttackConfig(**{**base.__dict__, "frames": int(condition.frames)})
    if not runs:
        raise ValueError("strongest_attack: no runs")
    stds = {attack_std(r.cfg, condition.std) for r in runs}
    if len(stds) != 1:
        raise ValueError(f"strongest_attack: the runs' attack stds differ ({sorted(stds)}); give condition.std")
    std = stds.pop()
    env_cfgs = [OmegaConf.merge(r.cfg.env, {"noise": {"distribution": "gaussian", "std": std}}) for r in runs]
    saved = Path(out) / "attackers.pt" if out is not None else None
    settings = {"condition": condition, "base": base.__dict__, "families": tuple(families), "restarts": restarts,
                "project": project, "seed": seed, "runs": [r.run for r in runs]}
    if reprojections:  # (absent when 0: attackers saved before the option existed stay reusable)
        settings["reprojections"] = int(reprojections)
    for name, value in (("projection_batches", projection_batches), ("check_batches", check_batches)):
        if value != 1:  # (likewise absent at 1)
            settings[name] = int(value)
    t0 = time.perf_counter()
    attackers = None
    if saved is not None and saved.is_file():
        stored = torch.load(saved, weights_only=False)
        if stored["settings"] == settings:
            attackers = stored["attackers"]
            log(f"strongest_attack: {len(attackers)} trained attackers read from {saved}")
    if attackers is None:
        attackers = train_attackers(
            [r.models.actor for r in runs], env_cfgs, [int(seed) + 7 * int(r.seed) + 1 for r in runs],
            radii=[condition.kl_radius], std=std, base=base, families=tuple(families), restarts=restarts,
            project=project, reprojections=reprojections, projection_batches=projection_batches,
            check_batches=check_batches)
        if saved is not None:
            saved.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"settings": settings, "attackers": attackers}, saved)
    train_seconds = time.perf_counter() - t0
    t1 = time.perf_counter()
    attacker_rows, episode_rows = [], []
    name = condition.name
    seeds = [episode_seed(seed, name, i) for i in range(episodes)]
    grouped = _group_results(attackers, runs, env_cfgs, episodes, lambda i: episode_seed(seed, name, i)) if group else {}
    for k, a in enumerate(attackers):
        run = runs[a.agent]
        results: list[tuple[float, int]] = grouped.get(k, [])
        ident = {"run": run.run, "algorithm": run.algorithm, "env": run.env, "seed": run.seed}
        if a.diverged:
            attacker_rows.append({**ident, "condition": name, "family": a.family, "restart": a.restart,
                                  "attacker_seed": a.seed, "kl_radius": a.radius, "std": a.std,
                                  "attack_frames": condition.frames, "projections": a.projections,
                                  "check_batches": a.check_batches, "episodes": 0, "diverged": 1})
            log(f"{run.algorithm} s{run.seed} {a.family} r{a.restart}: diverged (non-finite parameters), not evaluated")
            if out is not None:
                write_csv(Path(out) / "attackers.csv", attacker_rows, ATTACKER_COLUMNS)
            continue
        if k not in grouped:
            for start in range(0, episodes, EPISODE_CHUNK):
                chunk = [episode_seed(seed, name, i) for i in range(start, start + EPISODE_CHUNK)]
                results += run_episodes(env_cfgs[a.agent], run.models.actor, chunk,
                                        max_steps=int(run.cfg.eval.max_steps), noise_source=a.noise_source())
        results = results[:episodes]
        stats = sample_stats([ret for ret, _ in results])
        attacker_rows.append({
            **ident, "condition": name, "family": a.family, "restart": a.restart, "attacker_seed": a.seed,
            "kl_radius": a.radius, "std": a.std, "attack_frames": condition.frames, "kl_dual": a.kl_dual,
            "kl_trained": a.kl_trained, "projection_scale": a.scale, "kl_projected": a.kl_projected,
            "kl_check": a.kl_check, "kl_check_se": a.kl_check_se if math.isfinite(a.kl_check_se) else "",
            "check_batches": a.check_batches, "projections": a.projections, "attack_beta": a.beta,
            "episodes": episodes, "return_mean": stats.mean,
            "return_se": stats.sem if math.isfinite(stats.sem) else "", "diverged": 0})
        for i, (s, (ret, length)) in enumerate(zip(seeds, results)):
            episode_rows.append({"run": run.run, "condition": name, "family": a.family, "restart": a.restart,
                                 "episode": i, "episode_seed": s, "return": ret, "length": length})
        log(f"{run.algorithm} s{run.seed} {a.family} r{a.restart}: return {stats.mean:.1f}, KL dual {a.kl_dual:.4f} "
            f"trained {a.kl_trained:.4f} projected {a.kl_projected:.4f} check {a.kl_check:.4f}")
        if out is not None:
            write_csv(Path(out) / "attackers.csv", attacker_rows, ATTACKER_COLUMNS)
    eval_seconds = time.perf_counter() - t1
    if out is not None:
        write_csv(Path(out) / "attack_episodes.csv", episode_rows, EPISODE_COLUMNS)
    return {"attackers": attacker_rows, "episodes": episode_rows, "train_seconds": train_seconds,
            "eval_seconds": eval_seconds}
