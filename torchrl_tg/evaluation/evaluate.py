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

**Experiments, not labels.** The ``algorithm`` column is the label of the run's experiment
(:func:`~torchrl_tg.evaluation.experiments.experiment_labels`): the method's name, followed by what
differs where that name covers several experiments in one env (``tg_ppo kl=0.1`` and
``tg_ppo beta=1.0``; ``frames=...`` where budgets differ), with a warning naming the folders, so the
tables and figures pool the agents of one experiment only. Every row of the runs given is written
with its run's label (a resumed row too). A run that is another run twice (the same experiment,
seed and weights: a copied folder, a folder and its checkpoint, one folder under two spellings;
:func:`~torchrl_tg.evaluation.experiments.repeated_runs`) is evaluated once, as the first, with a
warning naming both; its rows are dropped.

**Group evaluation** (default, ``group=True``): the runs of one experiment (same config, other
seeds; :func:`~torchrl_tg.evaluation.experiments.experiment_key`) are evaluated together, every
noise and parameter-shift condition's episodes of all of them stepped as one batch of envs
(:func:`~torchrl_tg.evaluation.group_episodes.run_group_episodes`), each episode bit for bit the
per-policy path's (:func:`run_episodes`, still used for attackers, for noise distributions the
group path does not draw, and everywhere with ``group=False``).

**Cost on record.** Each block (a group or a run, and a condition) appends one row to ``cost.csv``
(:data:`COST_COLUMNS`): the path, its runs, episodes, episode steps, simulator steps and wall
time (attacker training included), so a campaign's evaluation can be planned from measurements.

A run that cannot be evaluated (missing or corrupt checkpoint, a crashed job) is reported in
``problems.txt`` and in the returned ``problems`` (one line each) and the other runs still
evaluate; so is each job of a Hydra sweep (its ``multirun.yaml``) that has no folder at all (never
started: :func:`~torchrl_tg.evaluation.runs.missing_jobs`).
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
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
from torchrl_tg.evaluation.experiments import experiment_labels, group_by_experiment, repeated_runs
from torchrl_tg.evaluation.group_episodes import EnvPool, run_group_episodes, supports
from torchrl_tg.evaluation.parameter_shift import mujoco_model
from torchrl_tg.evaluation.runs import (
    LoadedRun,
    RunError,
    discover_runs,
    load_run,
    missing_jobs,
    repeated_paths,
)
from torchrl_tg.training.factories import make_env

IDENTITY_COLUMNS = ("run", "algorithm", "env", "seed", "frames", "commit", "selection", "checkpoint_frames")
EPISODE_COLUMNS = ("episode", "episode_seed", "return", "length")
COLUMNS = IDENTITY_COLUMNS + CONDITION_COLUMNS + EPISODE_COLUMNS
CSV_NAME = "episodes.csv"
#: ``cost.csv``: one row per evaluated block; ``path`` is ``group`` or ``per_policy``, ``runs`` the
#: runs evaluated in it, ``steps`` the episode steps counted (the sum of the lengths), ``env_steps``
#: the simulator steps taken (the per-policy path steps finished envs until its chunk's last
#: episode ends), ``wall_s`` the block's wall time (attacker training included), ``started`` its
#: start (UTC). A resumed evaluation appends the rows of what it computed.
COST_COLUMNS = ("started", "path", "env", "algorithm", "runs", "condition", "kind", "episodes", "steps",
                "env_steps", "wall_s", "steps_per_s")
COST_NAME = "cost.csv"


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
                 stats: dict[str, int] | None = None) -> list[tuple[float, int]]:
    """``(return, length)`` of one deterministic (mean-action) episode per seed, stepped together.

    Why not ``env.rollout`` per episode (what this replaced): TorchRL's per-step TensorDict and
    transform plumbing costs many times the simulator's step (``docs/results/overheads.md``); the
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
        stats (dict, optional): receives ``env_steps`` (added), the simulator steps taken.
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
                if stats is not None:
                    stats["env_steps"] = stats.get("env_steps", 0) + n * reward.shape[1]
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


def _condition(run: LoadedRun, cond: Condition, cfg: EvaluationConfig) -> tuple[Any, Callable | None, Callable | None,
                                                                             dict[str, Any]]:
    """``(env config, shift, noise source, extra columns)`` of ``run`` under ``cond`` (trains the
    attacker of an adversary condition)."""
    extra: dict[str, Any] = cond.columns()
    env_cfg, shift, noise_source = run.cfg.env, None, None
    if isinstance(cond, NoiseCondition):
        env_cfg = _noise_env_cfg(run, cond.distribution, cond.std)
        if cond.std == 0:
            extra["noise"] = "none"  # std 0: the noiseless simulator, whatever the distribution
    elif isinstance(cond, ShiftCondition):
        noise = cond.env_noise(run.cfg.env.noise)  # the condition's noise (every method's), or the run's
        env_cfg = OmegaConf.merge(run.cfg.env, {"noise": noise})
        extra.update({"noise": noise["distribution"], "std": noise["std"]})
        shift = cond.parameter_shift
    else:
        env_cfg, noise_source, report = _attack(run, cond, cfg)
        extra.update(report)
    return env_cfg, shift, noise_source, extra


def _row(run: LoadedRun, cond: Condition, extra: dict[str, Any], i: int, s: int, ret: float, length: int) -> dict:
    r = {**run.identity(), "condition": cond.name, "kind": cond.kind, **extra,
         "episode": i, "episode_seed": s, "return": ret, "length": length}
    return {c: r.get(c, "") for c in COLUMNS}


def evaluate_block(run: LoadedRun, cond: Condition, cfg: EvaluationConfig, episodes: Sequence[int],
                   stats: dict[str, int] | None = None) -> list[dict]:
    """The rows of ``episodes`` (indices) of ``run`` under ``cond``, in chunks of :data:`EPISODE_CHUNK`
    (the per-policy path); ``stats`` receives ``env_steps``."""
    max_steps = int(run.cfg.eval.max_steps)
    env_cfg, shift, noise_source, extra = _condition(run, cond, cfg)
    wanted = set(episodes)
    rows = []
    for start in sorted({i - i % EPISODE_CHUNK for i in wanted}):
        indices = range(start, start + EPISODE_CHUNK)
        seeds = [episode_seed(cfg.seed, cond.name, i) for i in indices]
        results = run_episodes(env_cfg, run.models.actor, seeds, max_steps=max_steps,
                               noise_source=noise_source, shift=shift, stats=stats)
        for i, s, (ret, length) in zip(indices, seeds, results):
            if i in wanted:
                rows.append(_row(run, cond, extra, i, s, ret, length))
    return rows


def group_applies(run: LoadedRun, cond: Condition, cfg: EvaluationConfig) -> bool:
    """Whether ``cond`` of ``run``'s experiment goes through the group path: a noise or shift
    condition whose noise the group path draws (:func:`~torchrl_tg.evaluation.group_episodes.supports`)."""
    if not isinstance(cond, (NoiseCondition, ShiftCondition)):
        return False
    return supports(_condition(run, cond, cfg)[0])  # the env config its episodes run with


def evaluate_group_block(members: Sequence[tuple[LoadedRun, Sequence[int]]], cond: Condition,
                         cfg: EvaluationConfig, *, pool: EnvPool | None = None,
                         stats: dict[str, int] | None = None) -> list[dict]:
    """The rows of every ``(run, episode indices)`` of one experiment under ``cond`` (a noise or shift
    condition), all stepped together (:func:`~torchrl_tg.evaluation.group_episodes.run_group_episodes`):
    the rows :func:`evaluate_block` writes for each run, bit for bit. ``stats`` receives ``env_steps``."""
    first = members[0][0]
    env_cfg, shift, _, extra = _condition(first, cond, cfg)

    def seed_of(i: int) -> int:
        return episode_seed(cfg.seed, cond.name, i)

    result = run_group_episodes(env_cfg, [run.models.actor for run, _ in members], [eps for _, eps in members],
                                seed_of, max_steps=int(first.cfg.eval.max_steps), chunk=EPISODE_CHUNK,
                                shift=shift, pool=pool)
    if stats is not None:
        stats["env_steps"] = stats.get("env_steps", 0) + result.env_steps
    return [_row(run, cond, extra, i, seed_of(i), *result.episodes[a][i])
            for a, (run, eps) in enumerate(members) for i in sorted(set(eps))]


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of an ``episodes.csv`` (strings), or ``[]`` when it does not exist.

    A last line cut short by a kill during an append (no final newline) is removed from the file
    first: its episode is evaluated again, and the next append starts on a line of its own.
    """
    if not path.is_file():
        return []
    _drop_torn_tail(path)
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is not None and tuple(reader.fieldnames) != COLUMNS:
            raise ValueError(f"{str(path)!r}: columns {reader.fieldnames} are not this version's "
                             f"{list(COLUMNS)}; write to a new --out folder")
        return list(reader)


def _drop_torn_tail(path: Path) -> None:
    """Truncates ``path`` after its last newline when the file does not end with one."""
    with path.open("rb+") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        f.seek(0)
        data = f.read()
        f.truncate(data.rfind(b"\n") + 1)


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


def _append_cost(path: Path, row: dict[str, Any]) -> None:
    new = not path.is_file()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COST_COLUMNS))
        if new:
            w.writeheader()
        w.writerow({c: row.get(c, "") for c in COST_COLUMNS})


def _cost_row(path: str, runs: Sequence[LoadedRun], cond: Condition, rows: list[dict], env_steps: int,
              started: float, wall: float) -> dict[str, Any]:
    steps = sum(int(r["length"]) for r in rows)
    return {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)), "path": path,
            "env": runs[0].env, "algorithm": runs[0].algorithm, "runs": len(runs), "condition": cond.name,
            "kind": cond.kind, "episodes": len(rows), "steps": steps, "env_steps": env_steps,
            "wall_s": f"{wall:.3f}", "steps_per_s": f"{steps / wall:.1f}" if wall > 0 else ""}


def evaluate(
    paths: Sequence[str | Path],
    cfg: EvaluationConfig | None = None,
    *,
    out: str | Path,
    log: Callable[[str], None] | None = None,
    group: bool = True,
) -> dict[str, Any]:
    """Evaluates every run under ``paths`` over ``cfg``'s conditions into ``out/episodes.csv``.

    Args:
        paths: a path or a list of checkpoints, run folders or multirun folders (:func:`~torchrl_tg.evaluation.runs.discover_runs`).
        cfg: the grid, episodes, selection and seed (defaults: :class:`EvaluationConfig`).

    Keyword Args:
        out: the output folder (created); an existing ``episodes.csv`` there is resumed.
        log: receives one line per finished block (naming its run), per problem and per warning
            (default: stderr).
        group: evaluate the runs of one experiment together where the group path applies
            (:func:`group_applies`; the same rows, faster); ``False``: every run on its own (the
            per-policy path).

    Returns:
        ``{"rows": [...] (all rows of the CSV, strings), "problems": [one line per run or
        condition that could not be evaluated], "warnings": [one line per run found twice and per
        label covering several experiments], "runs": [run folders found], "csv": path,
        "cost": [this call's cost.csv rows]}``.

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
    warnings: list[str] = []

    def warn(line: str) -> None:
        warnings.append(line)
        log(f"warning: {line}")

    for line in repeated_paths(list(paths)):
        warn(line)
    loaded: list[tuple[LoadedRun, dict[str, list[int]]]] = []
    for run_dir in runs:
        todo = {c.name: [i for i in range(cfg.episodes) if (str(run_dir), c.name, i) not in done]
                for c in conditions}
        try:  # every run, evaluated already or not: its experiment's label and its repeats need it
            run = load_run(run_dir, selection=cfg.selection, threshold=cfg.selection_threshold,
                           policy=any(todo.values()))
        except RunError as err:
            problems.append(f"run {str(run_dir)!r} not evaluated: {err}")
            log(problems[-1])
            continue
        loaded.append((run, todo))
    repeats = repeated_runs([run for run, _ in loaded])
    for i, j in repeats.items():
        warn(f"run {loaded[i][0].run!r} is the same checkpoint as {loaded[j][0].run!r} (the same experiment, "
             f"seed and weights): evaluated once, as {loaded[j][0].run!r}")
    dropped = {loaded[i][0].run for i in repeats}
    loaded = [m for i, m in enumerate(loaded) if i not in repeats]
    labels, notes = experiment_labels([(run.run, run.cfg, run.frames) for run, _ in loaded])
    for (run, _), label in zip(loaded, labels):
        run.algorithm = label
    for line in notes:
        warn(line)
    label_of = {run.run: run.algorithm for run, _ in loaded}
    loaded = [(run, todo) for run, todo in loaded if any(todo.values())]
    costs: list[dict[str, Any]] = []

    def record(rows: list[dict], path: str, block_runs: Sequence[LoadedRun], cond: Condition,
               stats: dict[str, int], started: float, t0: float) -> None:
        wall = time.perf_counter() - t0
        _append(csv_path, rows)
        costs.append(_cost_row(path, block_runs, cond, rows, stats.get("env_steps", 0), started, wall))
        _append_cost(out / COST_NAME, costs[-1])
        for run in block_runs:
            mine = [r for r in rows if r["run"] == run.run]
            mean = sum(r["return"] for r in mine) / len(mine)
            log(f"{run.run} ({run.algorithm}, {run.env}, seed {run.seed}) {cond.name}: {len(mine)} episodes, "
                f"mean return {mean:.1f}")

    groups = group_by_experiment(loaded, lambda m: m[0].cfg) if group else [[m] for m in loaded]
    for members in groups:
        pool: EnvPool | None = None
        try:
            for cond in conditions:
                block = [(run, todo[cond.name]) for run, todo in members if todo[cond.name]]
                if not block:
                    continue
                if isinstance(cond, ShiftCondition):
                    try:
                        probe = make_env(block[0][0].cfg.env)
                        mujoco_model(probe)
                        probe.close()
                    except ValueError as err:
                        for run, _ in block:
                            problems.append(f"run {run.run!r}, condition {cond.name}: skipped ({err})")
                            log(problems[-1])
                        continue
                if group and group_applies(block[0][0], cond, cfg):
                    pool = pool or EnvPool(block[0][0].cfg.env)
                    stats: dict[str, int] = {}
                    started, t0 = time.time(), time.perf_counter()
                    rows = evaluate_group_block(block, cond, cfg, pool=pool, stats=stats)
                    record(rows, "group", [run for run, _ in block], cond, stats, started, t0)
                    continue
                for run, episodes in block:
                    stats = {}
                    started, t0 = time.time(), time.perf_counter()
                    rows = evaluate_block(run, cond, cfg, episodes, stats=stats)
                    record(rows, "per_policy", [run], cond, stats, started, t0)
        finally:
            if pool is not None:
                pool.close()
    rows = [{**r, "algorithm": label_of.get(r["run"], r["algorithm"])} for r in read_rows(csv_path)
            if r["run"] not in dropped]
    rows = _canonical(rows, [str(r) for r in runs], [c.name for c in conditions])
    if rows or csv_path.is_file():
        write_csv(csv_path, rows, COLUMNS)
    (out / "problems.txt").write_text("".join(p + "\n" for p in problems))
    return {"rows": rows, "problems": problems, "warnings": warnings, "runs": [str(r) for r in runs],
            "csv": str(csv_path), "cost": costs}
