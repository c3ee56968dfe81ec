"""Evaluation speed: group evaluation vs per-policy evaluation vs raw gymnasium stepping, interleaved.

For each env, each repetition runs, in turn: raw single-env ``env.step`` (random actions, resets
on done; ``gym.make`` excluded), :func:`torchrl_tg.evaluation.evaluate` with ``group=True`` and
with ``group=False`` on the same runs and condition (Gaussian velocity noise, std 0.1), each into a
fresh folder, everything included (loading the runs, building envs, writing the CSVs). Speeds are
episode steps (the sum of the episode lengths) per second of wall time, one process, one torch
thread; the ratios to the raw rate of the same repetition are the result. Each is also given per CPU
second of this process (``*_cpu``: ``time.process_time``), which on a loaded shared machine moves
far less than wall time between identical runs (other processes still share the caches). The two
paths' CSVs are checked equal.

Runs: Hopper, the 12 committed agents (``experiments/state/evaluation/hopper``: four methods x
three seeds, four experiments of three); HalfCheetah and Walker2d, three untrained agents (one
experiment; random-init actors: HalfCheetah episodes always run 1,000 steps, Walker2d's fall early).

    .venv/bin/python benchmarks/evaluation_speed.py --out docs/results/evaluation_speed

**The closed-loop raw rate** (``--closed-loop``, with ``--runs``): the same single-env ``env.step``
calls timed one by one inside a closed loop of the group's first agent (its deterministic action,
Gaussian velocity noise of ``--std`` added to ``qvel`` after each step), the policy call and the
noise outside the timer. It is what one env's step costs in any evaluation, where a policy runs
between steps: on a quiet machine it measured 1.15-1.20x the hot random-action rate on Walker2d,
HalfCheetah and Hopper v4 (``docs/results/evaluation_speed/2026-12-21-quiet/``), the same with
random actions and the policy call in between, so the difference is the caches the policy evicts,
not the trajectories' physics. The group path is reported against both.

``--runs FOLDER --env-id ID`` times a trained group instead (e.g. a MuJoCo campaign group of 15
agents), ``--std`` sets the noise, ``--no-per-policy`` skips the per-policy path (raw and group
only, interleaved: raw, group, raw per repetition), ``--seeds N`` the number of untrained agents.
Each row carries the SHA-256 of the group path's ``episodes.csv`` (``csv_sha256``, 16 hex digits):
two checkouts that compute the same episodes print the same digest (the runs' folder written as
``<runs>``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
IDS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5",
       "halfcheetah_v4": "HalfCheetah-v4", "walker2d_v4": "Walker2d-v4"}


def raw_rate(env_id: str, steps: int, seed: int = 0) -> float:
    """Single-env ``env.step`` steps per second of wall time."""
    return raw_rates(env_id, steps, seed)[0]


def raw_rates(env_id: str, steps: int, seed: int = 0) -> tuple[float, float]:
    """Single-env ``env.step`` steps per second of wall time and per CPU second of this process."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1000)]
    t, c = time.perf_counter(), time.process_time()
    for k in range(steps):
        _, _, term, trunc, _ = env.step(actions[k % 1000])
        if term or trunc:
            env.reset()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    env.close()
    return steps / wall, steps / cpu


def untrained_runs(name: str, folder: Path, seeds=(0, 1, 2)) -> Path:
    from omegaconf import OmegaConf

    from torchrl_tg.evaluation.runs import rebuild_models
    from torchrl_tg.training.config import compose_config
    from torchrl_tg.training.factories import make_env, make_models

    for s in seeds:
        cfg = compose_config([f"env={name}", f"seed={s}"])
        torch.manual_seed(s)
        env = make_env(cfg.env, seed=0)
        n = cfg.collector.num_envs * cfg.collector.num_workers
        models = make_models(cfg.algo, cfg.adversary, cfg.env, env, env_batch_shape=(n,) if n > 1 else ())
        env.close()
        plain = OmegaConf.to_container(cfg, resolve=True)
        rebuild_models(plain, models.state_dict())  # loads as the evaluation will
        (folder / f"s{s}" / "checkpoints").mkdir(parents=True)
        torch.save({"config": plain, "models": models.state_dict(), "frames": 0},
                   folder / f"s{s}" / "checkpoints" / "last.pt")
    return folder


def closed_loop_rate(run: Path, env_id: str, steps: int, std: float, seed: int = 0) -> float:
    """``env.step`` calls per CPU second of those calls alone, inside a closed loop of ``run``'s
    deterministic policy with Gaussian velocity noise ``std`` added to every ``qvel`` entry after
    each step (the policy, the noise and the resets outside the timer; see the module docstring)."""
    import gymnasium as gym
    import numpy as np

    from torchrl_tg.evaluation.group_episodes import _policy
    from torchrl_tg.evaluation.runs import load_run

    policy = _policy(load_run(run).models.actor)
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    low, high = float(env.action_space.low.min()), float(env.action_space.high.max())
    obs, _ = env.reset(seed=seed)
    data, nv = env.unwrapped.data, env.unwrapped.model.nv
    clock, spent = time.process_time, 0.0
    for k in range(steps):
        with torch.no_grad():
            action = policy(torch.as_tensor(obs, dtype=torch.float32)[None])["action"][0].clamp(low, high).numpy()
        c = clock()
        obs, _, term, trunc, _ = env.step(action)
        spent += clock() - c
        data.qvel[:] = data.qvel + rng.normal(0.0, std, nv)
        obs = env.unwrapped._get_obs()
        if term or trunc:
            obs, _ = env.reset(seed=seed + k + 1)
    env.close()
    return steps / spent


def timed_evaluate(runs: Path, episodes: int, group: bool, std: float = 0.1) -> tuple[float, int, str, float]:
    """Wall time, episode steps, the ``episodes.csv`` text and the CPU time of one full ``evaluate()``
    call."""
    from torchrl_tg.evaluation import EvaluationConfig
    from torchrl_tg.evaluation.evaluate import evaluate

    cfg = EvaluationConfig(episodes=episodes, noise=["gaussian"], stds=[std], seed=12345)
    with tempfile.TemporaryDirectory() as out:
        t, c = time.perf_counter(), time.process_time()
        report = evaluate(runs, cfg, out=out, log=lambda _: None, group=group)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        text = (Path(out) / "episodes.csv").read_text()
    return wall, sum(int(r["length"]) for r in report["rows"]), text, cpu


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--envs", nargs="+", default=list(IDS), choices=list(IDS))
    p.add_argument("--episodes", type=int, nargs="+", default=[10, 4, 4],
                   help="episodes per agent, per env in --envs order (default 10 4 4)")
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--raw-steps", type=int, default=5000)
    p.add_argument("--out", help="folder for results.json")
    p.add_argument("--runs", type=Path, help="a trained group to time instead of --envs' runs")
    p.add_argument("--env-id", help="with --runs: the env id its raw stepping is timed on")
    p.add_argument("--std", type=float, default=0.1, help="Gaussian velocity noise std (default 0.1)")
    p.add_argument("--no-per-policy", action="store_true", help="time raw stepping and the group path only")
    p.add_argument("--seeds", type=int, default=3, help="untrained agents per env (default 3)")
    p.add_argument("--closed-loop", action="store_true",
                   help="with --runs: also the closed-loop env.step rate of the group's first agent")
    a = p.parse_args(argv)
    if (a.runs is None) != (a.env_id is None):
        p.error("--runs and --env-id go together")
    if a.closed_loop and a.runs is None:
        p.error("--closed-loop needs --runs (a trained group)")
    torch.set_num_threads(1)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        jobs = ([(a.env_id, a.episodes[0], a.env_id, a.runs)] if a.runs is not None else
                [(name, episodes, IDS[name], None)
                 for name, episodes in zip(a.envs, a.episodes + [a.episodes[-1]] * len(a.envs))])
        for name, episodes, env_id, given in jobs:
            runs = (given if given is not None else ROOT / "experiments/state/evaluation/hopper" if name == "hopper"
                    else untrained_runs(name, Path(tmp) / name, seeds=range(a.seeds)))
            if a.closed_loop:  # the group's first agent runs the closed loop
                from torchrl_tg.evaluation.runs import discover_runs

                first = discover_runs([runs])[0]
            for rep in range(a.reps):
                row = {"env": name, "rep": rep, "episodes_per_agent": episodes, "std": a.std}
                raws = [raw_rates(env_id, a.raw_steps)]
                if a.closed_loop:
                    loops = [closed_loop_rate(first, env_id, a.raw_steps, a.std)]
                g_wall, g_steps, g_csv, g_cpu = timed_evaluate(runs, episodes, True, a.std)
                raws.append(raw_rates(env_id, a.raw_steps))
                if a.closed_loop:
                    loops.append(closed_loop_rate(first, env_id, a.raw_steps, a.std, seed=1))
                    loop = statistics.mean(loops)
                    row.update(closed_loop_env_step_per_cpu_s=loop, group_over_closed_loop_cpu=g_steps / g_cpu / loop)
                row.update(group_wall_s=g_wall, group_cpu_s=g_cpu, steps=g_steps, group_steps_per_s=g_steps / g_wall,
                           csv_sha256=hashlib.sha256(g_csv.replace(str(runs), "<runs>").encode()).hexdigest()[:16])
                if not a.no_per_policy:
                    p_wall, p_steps, p_csv, p_cpu = timed_evaluate(runs, episodes, False, a.std)
                    raws.append(raw_rates(env_id, a.raw_steps))
                raw, raw_cpu = (statistics.mean(x) for x in zip(*raws))
                if not a.no_per_policy:
                    row.update(per_policy_wall_s=p_wall, per_policy_cpu_s=p_cpu,
                               per_policy_steps_per_s=p_steps / p_wall,
                               per_policy_over_raw=p_steps / p_wall / raw,
                               per_policy_over_raw_cpu=p_steps / p_cpu / raw_cpu,
                               group_over_per_policy=p_wall / g_wall, same_csv=g_csv == p_csv)
                row.update(raw_steps_per_s=raw, raw_steps_per_cpu_s=raw_cpu, raw_spread=[w for w, _ in raws],
                           group_over_raw=g_steps / g_wall / raw, group_over_raw_cpu=g_steps / g_cpu / raw_cpu)
                results.append(row)
                print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()
                                  if k != "raw_spread"}), flush=True)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps({"command": " ".join(["benchmarks/evaluation_speed.py", *sys.argv[1:]]),
                                                      "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
