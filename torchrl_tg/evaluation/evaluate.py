"""Per-episode evaluation of trained runs over a grid of conditions, into one resumable tidy CSV.

:func:`evaluate` writes ``episodes.csv``: one row per (run, condition, episode) with the run's
identity (``run, algorithm, env, seed, frames, commit, selection, checkpoint_frames``), the
condition's columns (:data:`~torchrl_tg.evaluation.conditions.CONDITION_COLUMNS`) and the episode's
``episode, episode_seed, return, length``. Each episode is deterministic (mean action) and starts
from ``env.set_seed(episode_seed(...))``: its seed depends on the evaluation seed, the condition
and the episode index only, so every policy meets the same start states and noise streams, and an
episode computed again gives the same row. Rows are appended after each (run, condition) block;
rerunning the same command skips the (run, condition, episode) keys already in the file, and the
file is finally rewritten in canonical order, so an interrupted and resumed evaluation ends with
the same CSV as an uninterrupted one.

A run that cannot be evaluated (missing or corrupt checkpoint, a crashed job) is reported in
``problems.txt`` and in the returned ``problems`` (one line each) and the other runs still
evaluate; so is each job of a Hydra sweep (its ``multirun.yaml``) that has no folder at all (never
started: :func:`~torchrl_tg.evaluation.runs.missing_jobs`).
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from torchrl_tg.evaluation.aggregate import write_csv
from torchrl_tg.evaluation.conditions import (
    CONDITION_COLUMNS,
    AdversaryCondition,
    Condition,
    EvaluationConfig,
    NoiseCondition,
    ShiftCondition,
    episode_seed,
    make_conditions,
)
from torchrl_tg.evaluation.parameter_shift import ParameterShift, mujoco_model
from torchrl_tg.evaluation.runs import LoadedRun, RunError, discover_runs, load_run, missing_jobs
from torchrl_tg.training.factories import make_env

IDENTITY_COLUMNS = ("run", "algorithm", "env", "seed", "frames", "commit", "selection", "checkpoint_frames")
EPISODE_COLUMNS = ("episode", "episode_seed", "return", "length")
COLUMNS = IDENTITY_COLUMNS + CONDITION_COLUMNS + EPISODE_COLUMNS
CSV_NAME = "episodes.csv"


#: episodes stepped together, one batched policy call per step. Each block of a (run, condition)
#: runs its episodes in chunks of exactly this many envs, always episode indices ``[kC, (k+1)C)``
#: (a short last chunk is padded with the next indices, whose rows are dropped): a GEMM's rounding
#: can depend on its number of rows and on a row's position, and a deterministic policy in chaotic
#: dynamics turns a last-bit difference into another return, so a row must be computed in the same
#: chunk whatever ``--episodes`` is and whether the evaluation was resumed.
EPISODE_CHUNK = 10


@torch.no_grad()
def run_episodes(env_cfg: Any, policy: torch.nn.Module, seeds: Sequence[int], *, max_steps: int,
                 noise_source: Callable | None = None, shift: Callable[[Any], Any] | None = None,
                 ) -> list[tuple[float, int]]:
    """``(return, length)`` of one deterministic (mean-action) episode per seed, stepped together.

    Why not ``env.rollout`` per episode (what this replaced): TorchRL's per-step TensorDict and
    transform plumbing costs ~2 ms a step on these machines, 20-40x the simulator; the
    :class:`~torchrl_tg.collectors.VectorCollector` steps ``len(seeds)`` gymnasium envs with the
    same velocity noise (``env_cfg.noise``, or ``noise_source``) and one batched policy call per
    step. Env ``i``'s simulator and noise generator are seeded with ``seeds[i]``; an episode ends at
    its first ``done`` (terminated or truncated) or after ``max_steps`` steps. The envs keep stepping
    (auto-reset) until every episode has ended, so the batch never changes shape.

    Args:
        env_cfg: the run's env config (id, ``max_episode_steps``, noise).
        policy: the actor (a ``ProbabilisticActor``), run at its mean action.
        seeds: one seed per episode.

    Keyword Args:
        max_steps (int): the longest episode counted.
        noise_source (callable, optional): the transition noise (a trained adversary's
            ``noise_source()``), replacing the nominal draw; torch's global generator is seeded
            with ``seeds[0]`` for its draws.
        shift (callable, optional): ``gym_env -> context manager`` entered for every env for the
            whole rollout (a :class:`~torchrl_tg.evaluation.parameter_shift.ParameterShift`).
    """
    from contextlib import ExitStack

    from torchrl_tg.training.factories import vector_collector

    n = len(seeds)
    chunk = min(int(max_steps), 100)  # steps per rollout call
    col = vector_collector(env_cfg, policy, num_envs=n, frames_per_batch=n * chunk, seed=list(seeds),
                           noise_source=noise_source, exploration_type="deterministic", track_traj_ids=False)
    totals = np.zeros(n, np.float64)
    lengths = np.zeros(n, np.int64)
    open_ = np.ones(n, bool)
    steps = 0
    try:
        with ExitStack() as stack:
            if shift is not None:
                for env in col.envs:
                    stack.enter_context(shift(env))
            if noise_source is not None:
                torch.manual_seed(int(seeds[0]))  # the adversary's draws
            while open_.any() and steps < max_steps:
                batch = col.rollout()
                reward = batch["next", "reward"].reshape(n, -1).double().numpy()
                done = batch["next", "done"].reshape(n, -1).numpy()
                T = min(reward.shape[1], max_steps - steps)
                for i in np.flatnonzero(open_):
                    ends = np.flatnonzero(done[i, :T])
                    t = int(ends[0]) + 1 if ends.size else T
                    totals[i] += reward[i, :t].sum()
                    lengths[i] += t
                    open_[i] = not ends.size
                steps += T
    finally:
        col.shutdown()
    return [(float(r), int(length)) for r, length in zip(totals, lengths)]


def _noise_env_cfg(run: LoadedRun, distribution: str, std: float) -> Any:
    return OmegaConf.merge(run.cfg.env, {"noise": {"distribution": distribution if std > 0 else "none",
                                                   "std": float(std)}})


def _attack(run: LoadedRun, cond: AdversaryCondition, cfg: EvaluationConfig) -> tuple[Any, Callable, dict[str, Any]]:
    """Trains a fresh adversary against ``run``'s frozen policy; ``(env config, its noise source,
    report columns)``."""
    from torchrl_tg.evaluation.attack import AttackConfig, train_adversary

    noise = run.cfg.env.noise
    std = float(noise.std) if noise.distribution != "none" and float(noise.std) > 0 else 0.01
    if cond.std is not None:  # the ball's centre: a stated nominal std instead of the training one
        std = float(cond.std)
    env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": std}})
    seed = int(cfg.seed) + 7 * int(run.seed) + 1

    def make_env_fn(noise_source=None):
        return make_env(env_cfg, seed=seed, noise_source=noise_source)

    attack_cfg = AttackConfig(std=std, beta=cfg.attack_beta, kl_target=cond.kl_radius,
                              frames=cond.frames, frames_per_batch=min(1_000, cond.frames),
                              minibatch=min(100, cond.frames), seed=seed, gamma=cond.gamma, lmbda=cond.lmbda,
                              estimator=cond.estimator, state_independent=cond.state_independent)
    adversary, history = train_adversary(run.models.actor, make_env_fn, attack_cfg, env_cfg=env_cfg)
    last = history[-max(1, len(history) // 4):]  # the KL over the last quarter of the attack
    kls = [h["kl"] for h in last if math.isfinite(h["kl"])]
    report = {"kl_reached": sum(kls) / len(kls) if kls else float("nan"), "attack_beta": history[-1]["beta"],
              "std": std, "noise": "adversary"}

    return env_cfg, adversary.noise_source(), report


def evaluate_block(run: LoadedRun, cond: Condition, cfg: EvaluationConfig, episodes: Sequence[int]) -> list[dict]:
    """The rows of ``episodes`` (indices) of ``run`` under ``cond``, in chunks of :data:`EPISODE_CHUNK`."""
    max_steps = int(run.cfg.eval.max_steps)
    extra: dict[str, Any] = cond.columns()
    env_cfg, shift, noise_source = run.cfg.env, None, None
    if isinstance(cond, NoiseCondition):
        env_cfg = _noise_env_cfg(run, cond.distribution, cond.std)
        if cond.std == 0:
            extra["noise"] = "none"  # std 0: the noiseless simulator, whatever the distribution
    elif isinstance(cond, ShiftCondition):
        noise = run.cfg.env.noise
        extra.update({"noise": noise.distribution, "std": float(noise.std)})

        def shift(env):
            return ParameterShift(env, mass_scale=cond.mass_scale, friction_scale=cond.friction_scale)
    else:
        env_cfg, noise_source, report = _attack(run, cond, cfg)
        extra.update(report)
    wanted = set(episodes)
    rows = []
    for start in sorted({i - i % EPISODE_CHUNK for i in wanted}):
        indices = range(start, start + EPISODE_CHUNK)
        seeds = [episode_seed(cfg.seed, cond.name, i) for i in indices]
        results = run_episodes(env_cfg, run.models.actor, seeds, max_steps=max_steps,
                               noise_source=noise_source, shift=shift)
        for i, s, (ret, length) in zip(indices, seeds, results):
            if i in wanted:
                rows.append({**run.identity(), "condition": cond.name, "kind": cond.kind, **extra,
                             "episode": i, "episode_seed": s, "return": ret, "length": length})
    return [{c: r.get(c, "") for c in COLUMNS} for r in rows]


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of an ``episodes.csv`` (strings), or ``[]`` when it does not exist."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is not None and tuple(reader.fieldnames) != COLUMNS:
            raise ValueError(f"{str(path)!r}: columns {reader.fieldnames} are not this version's "
                             f"{list(COLUMNS)}; write to a new --out folder")
        return list(reader)


def _append(path: Path, rows: list[dict]) -> None:
    new = not path.is_file()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS))
        if new:
            w.writeheader()
        w.writerows(rows)


def _canonical(rows: list[dict[str, str]], run_order: list[str], cond_order: list[str]) -> list[dict[str, str]]:
    ri = {r: i for i, r in enumerate(run_order)}
    ci = {c: i for i, c in enumerate(cond_order)}
    return sorted(rows, key=lambda r: (ri.get(r["run"], len(ri)), r["run"], ci.get(r["condition"], len(ci)),
                                       r["condition"], int(r["episode"])))


def evaluate(
    paths: Sequence[str | Path],
    cfg: EvaluationConfig | None = None,
    *,
    out: str | Path,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Evaluates every run under ``paths`` over ``cfg``'s conditions into ``out/episodes.csv``.

    Args:
        paths: a path or a list of checkpoints, run folders or multirun folders (:func:`~torchrl_tg.evaluation.runs.discover_runs`).
        cfg: the grid, episodes, selection and seed (defaults: :class:`EvaluationConfig`).

    Keyword Args:
        out: the output folder (created); an existing ``episodes.csv`` there is resumed.
        log: receives one line per finished block and per problem (default: stderr).

    Returns:
        ``{"rows": [...] (all rows of the CSV, strings), "problems": [one line per run or
        condition that could not be evaluated], "runs": [run folders found], "csv": path}``.

    Raises:
        ValueError: no run folder found under ``paths``, or a path that does not exist.
    """
    cfg = cfg or EvaluationConfig()
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / CSV_NAME
    if isinstance(paths, (str, Path)):
        paths = [paths]
    runs = discover_runs(list(paths))
    if not runs:
        raise ValueError(f"no run folder (checkpoints/, summary.json or .hydra/) under {list(map(str, paths))}")
    conditions = make_conditions(cfg)
    existing = read_rows(csv_path)
    done = {(r["run"], r["condition"], int(r["episode"])) for r in existing}
    problems: list[str] = [line for p in dict.fromkeys(Path(p) for p in paths) for line in missing_jobs(p)]
    for line in problems:
        log(line)
    for run_dir in runs:
        todo = {c.name: [i for i in range(cfg.episodes) if (str(run_dir), c.name, i) not in done]
                for c in conditions}
        if not any(todo.values()):
            continue
        try:
            run = load_run(run_dir, selection=cfg.selection, threshold=cfg.selection_threshold)
        except RunError as err:
            problems.append(f"run {str(run_dir)!r} not evaluated: {err}")
            log(problems[-1])
            continue
        for cond in conditions:
            if not todo[cond.name]:
                continue
            if isinstance(cond, ShiftCondition):
                try:
                    probe = make_env(run.cfg.env)
                    mujoco_model(probe)
                    probe.close()
                except ValueError as err:
                    problems.append(f"run {str(run_dir)!r}, condition {cond.name}: skipped ({err})")
                    log(problems[-1])
                    continue
            rows = evaluate_block(run, cond, cfg, todo[cond.name])
            _append(csv_path, rows)
            mean = sum(r["return"] for r in rows) / len(rows)
            log(f"{run.algorithm} {run.env} s{run.seed} {cond.name}: {len(rows)} episodes, mean return {mean:.1f}")
    rows = _canonical(read_rows(csv_path), [str(r) for r in runs], [c.name for c in conditions])
    if rows:
        write_csv(csv_path, rows, COLUMNS)
    (out / "problems.txt").write_text("".join(p + "\n" for p in problems))
    return {"rows": rows, "problems": problems, "runs": [str(r) for r in runs], "csv": str(csv_path)}
