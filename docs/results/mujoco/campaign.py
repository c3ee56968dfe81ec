"""The MuJoCo experiment of issue 27 (docs/results/mujoco/PLAN.md): train, watch, save and restore.

    python docs/results/mujoco/campaign.py train --worker 0 --workers 2   # one of two workers
    python docs/results/mujoco/campaign.py status                          # frames per job
    python docs/results/mujoco/campaign.py save-state                      # into experiments/state/mujoco
    python docs/results/mujoco/campaign.py restore-state                   # from it, where runs are missing
    python docs/results/mujoco/campaign.py evaluate [--wait]               # every trained group, weak + strong
    python docs/results/mujoco/campaign.py attack [--wait]                 # strongest of 4 attackers per agent
    python docs/results/mujoco/campaign.py attack_strong [--wait]          # the same around std 0.1, 5 agents
    python docs/results/mujoco/campaign.py grid [--wait]                   # mass x friction under the weak noise
    python docs/results/mujoco/campaign.py sweep [--wait]                  # exploratory: std 0.02-0.05 (0.3)
    python docs/results/mujoco/campaign.py collect                         # -> episodes.csv, cost.csv here

Each job is one 15-seed group (``train.py ... num_seeds=15``) in ``RUNS/<env>/<method>/``
(``RUNS``: ``$TG_CAMPAIGN_RUNS``, default ``/work/runs/mujoco``, outside the work tree so that a
session's new checkout keeps it). A worker takes the next job, in :data:`JOBS` order, that is
neither complete nor held by a live worker (a lock file with its pid), and runs it to the end;
rerunning the same command continues a group from its checkpoints. Workers log to
``RUNS/<env>/<method>.log``.

Run the workers from a git worktree at a fixed commit, so that work in progress in a developer's
checkout never reaches a training run (each job starts ``train.py`` of the tree ``campaign.py``
lives in)::

    git worktree add /work/campaign <commit>
    cd /work/campaign && nohup /work/main/.venv/bin/python docs/results/mujoco/campaign.py train --worker 0 --workers 2 &
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
RUNS = Path(os.environ.get("TG_CAMPAIGN_RUNS", "/work/runs/mujoco"))
STATE = ROOT / "experiments" / "state" / "mujoco"
#: groups whose every phase is collected and whose state left STATE: ``"<env>/<method>"`` -> the
#: commit that last held it (``restore-state`` brings it back from there; the phases skip them)
FINAL = STATE / "FINAL.json"

FRAMES = 1_000_000
SEEDS = 15
#: every method's overrides (PLAN.md, "Methods"); the label is the run folder's name
METHODS = {
    "tg_thesis": ["algo=tg_ppo", "env.noise.distribution=gaussian", "env.noise.std=0.01",
                  "adversary.kl_target=null", "adversary.beta=1.0", "adversary.collection=nominal",
                  "adversary.clip_epsilon=null"],
    "ppo-G": ["algo=ppo", "env.noise.distribution=gaussian", "env.noise.std=0.01"],
    "ppo-U": ["algo=ppo", "env.noise.distribution=uniform", "env.noise.std=0.01"],
    "ppo": ["algo=ppo", "env.noise.distribution=none"],
    "tg_default": ["algo=tg_ppo", "env.noise.distribution=gaussian", "env.noise.std=0.01"],
    "kl_ball": ["algo=ppo", "env.noise.distribution=kl_ball", "env.noise.std=0.01", "env.noise.kl_radius=0.1"],
}
ENVS = ["hopper_v4", "walker2d_v4", "halfcheetah_v4"]
#: the 3M-frame extension (PLAN.md, "Scale" and change log 2026-12-21 06:00): on Hopper, DR-G and both
#: TG-PPO variants trained for the thesis's 3M frames, each a fresh group with its 1M method's
#: overrides (the learning rate annealed over 3M frames, as the thesis's CleanRL PPO), after the 18
LONG_FRAMES = 3_000_000
LONG = {f"{m}_3M": m for m in ("ppo-G", "tg_thesis", "tg_default")}
#: the jobs in training order (PLAN.md, "Order"), the extension last
JOBS = [(env, method) for env in ENVS for method in METHODS] + [("hopper_v4", m) for m in LONG]


def frames_of(method: str) -> int:
    """A job's frames per seed."""
    return LONG_FRAMES if method in LONG else FRAMES


def common(method: str) -> list[str]:
    """The overrides every job shares, at its own number of frames."""
    frames = frames_of(method)
    return [f"num_seeds={SEEDS}", "seed=0", f"collector.total_frames={frames}", "checkpoint_interval=50000",
            f"eval.interval={frames}", "eval.episodes=5", "logger=csv", "logger.progress_bar=false"]


#: the thesis's two conditions (PLAN.md, "Evaluation"): 50 deterministic episodes per agent, the same
#: episode seeds for every agent (``--seed``), Gaussian velocity noise std 0.01 (weak) and 0.1 (strong)
EVAL_ARGS = ["--noise", "gaussian", "--std", "0.01", "0.1", "--episodes", "50", "--seed", "12345",
             "--no-figures"]
HERE = Path(__file__).resolve().parent
#: the tidy per-episode CSV every number of the results is recomputed from (analyze.py)
EPISODES_CSV = HERE / "episodes.csv"
EPISODE_FIELDS = ("env", "method", "seed", "frames", "condition", "noise", "std", "episode", "episode_seed",
                  "return", "length", "commit")


def job_dir(env: str, method: str) -> Path:
    return RUNS / env / method


#: the strongest-of-attacks protocol (PLAN.md, "Evaluation"; issue 25): per agent 2 families (state-
#: independent, state-dependent) x 2 restarts, 10k frames each, KL 0.1 nats per step around the
#: nominal Gaussian std 0.01 for every method (vanilla PPO included), 50 episodes per attacker
ATTACK_ARGS = ["--radius", "0.1", "--std", "0.01", "--frames", "10000", "--episodes", "50"]
#: its condition's name in the tidy CSV (the worst attacker's episodes of each agent)
ATTACK_CONDITION = "strongest_kl0.1_std0.01"
#: the same protocol around the strong condition's std 0.1 (PLAN.md change log, 2026-12-20 21:25):
#: the first 5 agents of each group (``--agents 5``: the runs in sorted folder order, the same seeds
#: for every method), each projection round and the KL check pooled over 5 batches of the attacker's
#: own states, one more projection round (issue 25: every attacker's KL within 10% of its radius)
ATTACK_STRONG_ARGS = ["--radius", "0.1", "--std", "0.1", "--frames", "10000", "--episodes", "50", "--agents", "5",
                      "--reprojections", "1", "--projection-batches", "5", "--check-batches", "5"]
ATTACK_STRONG_CONDITION = "strongest_kl0.1_std0.1"
ATTACKER_FIELDS = ("env", "method", "seed", "family", "restart", "attacker_seed", "kl_radius", "std",
                   "attack_frames", "kl_trained", "projection_scale", "kl_check", "kl_check_se", "check_batches",
                   "projections", "attack_beta", "episodes", "return_mean", "return_se", "diverged", "worst")


#: the parameter-shift grid (PLAN.md, "Evaluation"): body mass x sliding friction scales 0.8, 1.0,
#: 1.2 each, every method under the weak noise (Gaussian std 0.01), 20 episodes per point and agent
GRID_ARGS = ["--noise", "gaussian", "--std", "--mass", "0.8", "1.0", "1.2", "--friction", "0.8", "1.0", "1.2",
             "--episodes", "20", "--seed", "12345", "--no-figures"]
GRID_FIELDS = ("env", "method", "seed", "condition", "mass_scale", "friction_scale", "noise", "std", "episodes",
               "return_mean", "return_sd")


def grid_dir(env: str, method: str) -> Path:
    return RUNS / "grid" / env / method


#: the exploratory noise-level sweep (PLAN.md change log 2026-12-21 10:00): Gaussian velocity noise
#: between the weak and the strong std (HalfCheetah, which loses little at 0.1, also above it), 50
#: episodes per agent on the evaluation's episode seeds
SWEEP_STDS = {"halfcheetah_v4": ("0.02", "0.03", "0.05", "0.2", "0.3")}
SWEEP_STDS_DEFAULT = ("0.02", "0.03", "0.05")
SWEEP_ARGS = ["--noise", "gaussian", "--episodes", "50", "--seed", "12345", "--no-figures"]
SWEEP_FIELDS = ("env", "method", "seed", "condition", "noise", "std", "episodes", "return_mean", "return_sd")


def sweep_dir(env: str, method: str) -> Path:
    return RUNS / "sweep" / env / method


def attack_dir(env: str, method: str) -> Path:
    return RUNS / "attack" / env / method


def attack_strong_dir(env: str, method: str) -> Path:
    return RUNS / "attack_strong" / env / method


def eval_dir(env: str, method: str) -> Path:
    """Where a group's evaluation writes (``torchrl-tg-evaluate --out``; it resumes its CSV there)."""
    return RUNS / "eval" / env / method


def command(env: str, method: str) -> list[str]:
    """The ``train.py`` command of a job (rerun as it is, it continues the group)."""
    out = job_dir(env, method)
    cmd = [sys.executable, str(ROOT / "train.py"), f"env={env}", *METHODS[LONG.get(method, method)], *common(method),
           f"hydra.run.dir={out}"]
    if (out / "s0" / "checkpoints" / "last.pt").is_file():
        cmd.append(f"resume={out}")
    return cmd


def frames_done(env: str, method: str) -> list[int]:
    """Frames of each seed's last checkpoint (0 where none)."""
    import torch

    out = []
    for s in range(SEEDS):
        pt = job_dir(env, method) / f"s{s}" / "checkpoints" / "last.pt"
        out.append(int(torch.load(pt, weights_only=True, map_location="cpu")["frames"]) if pt.is_file() else 0)
    return out


def complete(env: str, method: str) -> bool:
    index = job_dir(env, method) / "seed_group.json"
    if not index.is_file():
        return False
    status = json.loads(index.read_text()).get("status")
    return isinstance(status, list) and all(s == "complete" for s in status)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True


def _claim(env: str, method: str, suffix: str = ".lock") -> bool:
    lock = job_dir(env, method).with_suffix(suffix)
    lock.parent.mkdir(parents=True, exist_ok=True)
    if lock.exists():
        try:
            if _alive(int(lock.read_text().strip() or 0)):
                return False
        except ValueError:
            pass
        lock.unlink(missing_ok=True)  # a dead worker's lock
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def train(worker: int, workers: int, only: list[str] | None) -> None:
    while True:
        todo = [j for j in JOBS if not complete(*j) and (only is None or j[1] in only or j[0] in only)]
        # each worker prefers its own share of the order, then takes what is left
        mine = todo[worker::workers] + [j for j in todo if j not in todo[worker::workers]]
        job = next((j for j in mine if _claim(*j)), None)
        if job is None:
            print(f"worker {worker}: nothing left to take", flush=True)
            return
        env, method = job
        log = job_dir(env, method).with_suffix(".log")
        tic = time.time()
        print(f"worker {worker}: {env}/{method} -> {job_dir(env, method)} (log {log})", flush=True)
        try:
            with open(log, "a") as f:
                f.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(command(env, method))}\n")
                f.flush()
                rc = subprocess.call(command(env, method), stdout=f, stderr=subprocess.STDOUT, cwd=ROOT,
                                     env=child_env())
        finally:
            job_dir(env, method).with_suffix(".lock").unlink(missing_ok=True)
        print(f"worker {worker}: {env}/{method} exit {rc} after {time.time() - tic:.0f} s", flush=True)
        if rc != 0:
            print(f"worker {worker}: stopping (see {log})", flush=True)
            return


def evaluated(env: str, method: str) -> bool:
    return (eval_dir(env, method) / "DONE.json").is_file()


def attacked(env: str, method: str) -> bool:
    return (attack_dir(env, method) / "DONE.json").is_file()


def attacked_strong(env: str, method: str) -> bool:
    return (attack_strong_dir(env, method) / "DONE.json").is_file()


def gridded(env: str, method: str) -> bool:
    return (grid_dir(env, method) / "DONE.json").is_file()


def swept(env: str, method: str) -> bool:
    return (sweep_dir(env, method) / "DONE.json").is_file()


def sweepable(env: str, method: str) -> bool:
    """Evaluated, with its agents still on this machine (the sweep came after the 18 groups were
    final: it runs where their policies are, not from the committed state)."""
    return evaluated(env, method) and (job_dir(env, method) / "s0" / "checkpoints").is_dir()


#: the two attack phases: their output folder, done flag and condition name in the tidy CSV
ATTACKS = {"attack": (attack_dir, attacked, ATTACK_CONDITION),
           "attack_strong": (attack_strong_dir, attacked_strong, ATTACK_STRONG_CONDITION)}


#: the evaluation phases: name -> (ready, done, output folder, command)
PHASES = {
    "evaluate": (complete, evaluated, eval_dir,
                 lambda env, method: [sys.executable, "-m", "torchrl_tg.evaluation.cli", str(job_dir(env, method)),
                                      "--out", str(eval_dir(env, method)), *EVAL_ARGS]),
    "attack": (evaluated, attacked, attack_dir,
               lambda env, method: [sys.executable, str(HERE.parent / "evaluation" / "strongest_attack" / "run.py"),
                                    str(job_dir(env, method)), "--out", str(attack_dir(env, method)), *ATTACK_ARGS]),
    "attack_strong": (evaluated, attacked_strong, attack_strong_dir,
                      lambda env, method: [sys.executable,
                                           str(HERE.parent / "evaluation" / "strongest_attack" / "run.py"),
                                           str(job_dir(env, method)), "--out", str(attack_strong_dir(env, method)),
                                           *ATTACK_STRONG_ARGS]),
    "grid": (evaluated, gridded, grid_dir,
             lambda env, method: [sys.executable, "-m", "torchrl_tg.evaluation.cli", str(job_dir(env, method)),
                                  "--out", str(grid_dir(env, method)), *GRID_ARGS]),
    "sweep": (sweepable, swept, sweep_dir,
              lambda env, method: [sys.executable, "-m", "torchrl_tg.evaluation.cli", str(job_dir(env, method)),
                                   "--out", str(sweep_dir(env, method)), *SWEEP_ARGS,
                                   "--std", *SWEEP_STDS.get(env, SWEEP_STDS_DEFAULT)]),
}
#: phases that run on final groups too (their results are not part of what makes a group final)
AFTER_FINAL = ("sweep",)


def child_env() -> dict[str, str]:
    """The environment of a job's process: one torch thread, and ``ROOT`` first on ``PYTHONPATH``.

    Why the path: a script run by its path (``.../strongest_attack/run.py``) puts its own folder
    first on ``sys.path``, not the tree's root, so ``import torchrl_tg`` would find the venv's
    editable install, i.e. the developers' working tree, instead of the code of the tree this file
    is in (which the attack phases did until 2026-12-21: PLAN.md change log). ``train.py`` and
    ``-m`` commands run from ``ROOT`` found it already; the path makes every job say the same.
    """
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "OMP_NUM_THREADS": "1",
            "PYTHONPATH": str(ROOT) if not path else str(ROOT) + os.pathsep + path}


def run_phase(phase: str, wait: bool) -> None:
    """Runs ``phase`` (:data:`PHASES`: ``evaluate`` every trained group with :data:`EVAL_ARGS`,
    ``attack`` every evaluated one with :data:`ATTACK_ARGS`, ``attack_strong`` with
    :data:`ATTACK_STRONG_ARGS`, ``grid`` with :data:`GRID_ARGS`) on each group it has not done, one at a
    time, with the code of the tree this file is in; with ``wait``, keeps looking until it has done
    every job. A killed evaluation resumes from its ``episodes.csv``, a killed attack from its
    trained attackers (``attackers.pt``) once they are all trained."""
    ready, done, folder, command_of = PHASES[phase]
    while True:
        finals = _finals()  # their results are committed (collect keeps them)
        todo = [j for j in JOBS if ready(*j) and not done(*j) and (phase in AFTER_FINAL or "/".join(j) not in finals)]
        job = next((j for j in todo if _claim(*j, suffix=f".{phase}.lock")), None)
        if job is None:
            if not wait or all(done(*j) or (phase not in AFTER_FINAL and "/".join(j) in finals) for j in JOBS):
                print(f"{phase}: nothing left to do now", flush=True)
                return
            time.sleep(60)
            continue
        env, method = job
        out, cmd = folder(env, method), command_of(env, method)
        out.mkdir(parents=True, exist_ok=True)
        tic = time.time()
        print(f"{phase}: {env}/{method} -> {out}", flush=True)
        try:
            with open(out / f"{phase}.log", "a") as f:
                f.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(cmd)}\n")
                f.flush()
                rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, env=child_env())
        finally:
            job_dir(env, method).with_suffix(f".{phase}.lock").unlink(missing_ok=True)
        wall = time.time() - tic
        print(f"{phase}: {env}/{method} exit {rc} after {wall:.0f} s", flush=True)
        if rc != 0:
            print(f"{phase}: stopping (see {out / f'{phase}.log'})", flush=True)
            return
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        (out / "DONE.json").write_text(json.dumps({"command": cmd, "evaluation_commit": commit,
                                                   "wall_s": round(wall, 1)}, indent=1))


def collect() -> None:
    """Writes the tidy per-episode CSV (:data:`EPISODES_CSV`, one row per agent, condition and
    episode, over every evaluated group), ``eval_cost.csv`` (each evaluated block's wall time
    and steps per second, from the evaluations' ``cost.csv``), ``train_cost.csv`` (each trained
    group's :func:`training_cost`), ``curves.csv`` (each trained group's :func:`learning_curve`) and,
    once groups are attacked, gridded and swept, ``attackers.csv``, ``grid_agents.csv`` and
    ``sweep_agents.csv`` (:func:`_agent_rows`) beside this file. Each file keeps its committed rows of the groups (and conditions) that ``RUNS``
    no longer holds (:func:`_keep_committed`)."""
    rows, cost = [], []
    for env, method in JOBS:
        out = eval_dir(env, method)
        if not evaluated(env, method):
            continue
        with (out / "episodes.csv").open() as f:
            for r in csv.DictReader(f):
                seed = Path(r["run"]).name
                rows.append({"env": r["env"], "method": method, "seed": int(seed[1:]), "frames": r["frames"],
                             "condition": r["condition"], "noise": r["noise"], "std": r["std"],
                             "episode": r["episode"], "episode_seed": r["episode_seed"],
                             "return": f"{float(r['return']):.3f}", "length": r["length"],
                             "commit": (r["commit"] or "")[:12]})
        if (out / "cost.csv").is_file():
            with (out / "cost.csv").open() as f:
                cost += [{"job": f"{env}/{method}", **r} for r in csv.DictReader(f)]
    attackers = []
    for phase, (_, done, _) in ATTACKS.items():
        for env, method in JOBS:
            if done(env, method):
                found, episodes = _attack_rows(env, method, phase)
                attackers += found
                rows += episodes
    attackers = _keep_committed(HERE / "attackers.csv", attackers, ("env", "method", "std"))
    if attackers:
        _write(HERE / "attackers.csv", attackers, ATTACKER_FIELDS)
    for name, flag, folder, fields in (("grid_agents.csv", gridded, grid_dir, GRID_FIELDS),
                                       ("sweep_agents.csv", swept, sweep_dir, SWEEP_FIELDS)):
        agents = _keep_committed(HERE / name, [row for j in JOBS if flag(*j) for row in _agent_rows(folder(*j), j[1])],
                                 ("env", "method"))
        if agents:
            _write(HERE / name, agents, fields)
    curves = _keep_committed(HERE / "curves.csv", [row for j in JOBS if complete(*j) for row in learning_curve(*j)],
                             ("env", "method"))
    if curves:
        _write(HERE / "curves.csv", curves, list(curves[0]))
    train_cost = _keep_committed(HERE / "train_cost.csv",
                                 [c for c in (training_cost(*j) for j in JOBS if complete(*j)) if c is not None],
                                 ("job",))
    if train_cost:
        _write(HERE / "train_cost.csv", train_cost, list(train_cost[0]))
    rows = _keep_committed(EPISODES_CSV, rows, ("env", "method", "condition"))
    rows.sort(key=lambda r: (r["env"], r["method"], int(r["seed"]), r["condition"], int(r["episode"])))
    _write(EPISODES_CSV, rows, EPISODE_FIELDS)
    cost = _keep_committed(HERE / "eval_cost.csv", cost, ("job", "condition"))
    if cost:
        _write(HERE / "eval_cost.csv", cost, list(cost[0]))
    print(f"collect: {len(rows)} episode rows of {len({(r['env'], r['method']) for r in rows})} groups -> "
          f"{EPISODES_CSV}")


def _keep_committed(path: Path, rows: list[dict], key: tuple[str, ...]) -> list[dict]:
    """``rows`` and, after them, the rows of the existing ``path`` whose ``key`` none of ``rows`` has.

    ``collect`` rebuilds its CSVs from ``RUNS``; a group whose outputs are not there (a new machine,
    or a finished group whose state was dropped from ``experiments/state`` once its results were
    committed) keeps its committed rows instead of vanishing from the results. Rows of a key that
    ``RUNS`` has again replace the committed ones."""
    if not path.is_file():
        return rows
    fresh = {tuple(str(r[k]) for k in key) for r in rows}
    with path.open() as f:
        kept = [r for r in csv.DictReader(f) if tuple(r[k] for k in key) not in fresh]
    for k in sorted({tuple(r[k] for k in key) for r in kept}):
        n = sum(tuple(r[f] for f in key) == k for r in kept)
        print(f"collect: {path.name}: kept the committed {n} rows of {'/'.join(k)} (not in {RUNS})")
    return rows + kept


def _attack_rows(env: str, method: str, phase: str = "attack") -> tuple[list[dict], list[dict]]:
    """A group's attackers of one attack phase (:data:`ATTACKS`: every attacker's KLs, mean and SE;
    ``worst`` marks each agent's lowest mean, the protocol's worst case) and the worst attacker's
    episodes as tidy rows of the phase's condition (:data:`ATTACK_CONDITION` or
    :data:`ATTACK_STRONG_CONDITION`; the other attackers' episodes stay in the run folder)."""
    folder, _, condition = ATTACKS[phase]
    out = folder(env, method)
    with (out / "attackers.csv").open() as f:
        found = list(csv.DictReader(f))
    worst: dict[str, dict] = {}
    for r in found:
        # (absent from attack runs before the column; there a diverged attacker, evaluated with NaN
        # logits, shows as a NaN kl_check)
        r["diverged"] = r.get("diverged") or ("0" if math.isfinite(float(r.get("kl_check") or 0.0)) else "1")
        if r["diverged"] != "0":  # training diverged: no attacker inside the ball (strongest_attack)
            continue
        if r["run"] not in worst or float(r["return_mean"]) < float(worst[r["run"]]["return_mean"]):
            worst[r["run"]] = r
    frames = {}
    with (eval_dir(env, method) / "episodes.csv").open() as f:
        for r in csv.DictReader(f):
            frames[Path(r["run"]).name] = (r["frames"], (r["commit"] or "")[:12])
    attackers = [{**{k: r[k] for k in ATTACKER_FIELDS if k in r}, "env": r["env"], "method": method,
                  "seed": int(r["seed"]), "worst": int(worst.get(r["run"]) is r)} for r in found]
    episodes = []
    with (out / "attack_episodes.csv").open() as f:
        for r in csv.DictReader(f):
            w = worst[r["run"]]
            if (r["family"], r["restart"]) != (w["family"], w["restart"]):
                continue
            seed = Path(r["run"]).name
            episodes.append({"env": w["env"], "method": method, "seed": int(seed[1:]), "frames": frames[seed][0],
                             "condition": condition, "noise": "gaussian", "std": w["std"],
                             "episode": r["episode"], "episode_seed": r["episode_seed"],
                             "return": f"{float(r['return']):.3f}", "length": r["length"], "commit": frames[seed][1]})
    return attackers, episodes


#: batches per point of the learning curves (10 x 2,048 = 20,480 frames per seed)
CURVE_BATCHES = 10


def learning_curve(env: str, method: str) -> list[dict]:
    """A trained group's learning curve (thesis Figures 5.6-5.7): per window of
    :data:`CURVE_BATCHES` batches, each seed's mean ``train/episode_return`` over the window, then
    the mean and standard error across the seeds (every seed of a group logs the same frames)."""
    per_seed = []
    for s in range(SEEDS):
        logs = sorted(job_dir(env, method).glob(f"s{s}/logs/*/scalars/train/episode_return.csv"))
        if logs:
            with logs[0].open() as f:
                per_seed.append({int(r[0]): float(r[1]) for r in csv.reader(f) if r})
    if not per_seed:
        return []
    frames = sorted(set.intersection(*(set(c) for c in per_seed)))
    out = []
    for i in range(0, len(frames) - CURVE_BATCHES + 1, CURVE_BATCHES):
        window = frames[i:i + CURVE_BATCHES]
        means = [sum(c[f] for f in window) / len(window) for c in per_seed]
        m = sum(means) / len(means)
        se = (sum((x - m) ** 2 for x in means) / (len(means) - 1) / len(means)) ** 0.5 if len(means) > 1 else 0.0
        out.append({"env": env, "method": method, "frames": window[-1], "seeds": len(means),
                    "return_mean": round(m, 2), "return_se": round(se, 2)})
    return out


def _agent_rows(folder: Path, method: str) -> list[dict]:
    """A group's grid or sweep evaluation (its ``folder``) as one row per (agent, condition): the
    mean and SD of its episodes' returns (the episodes themselves stay in the run folder's
    ``episodes.csv``); the grid's rows also carry their point's mass and friction scales."""
    per: dict[tuple, list[dict]] = {}
    with (folder / "episodes.csv").open() as f:
        for r in csv.DictReader(f):
            per.setdefault((int(Path(r["run"]).name[1:]), r["condition"]), []).append(r)
    out = []
    for (seed, cond), rows in sorted(per.items()):
        x = [float(r["return"]) for r in rows]
        m = sum(x) / len(x)
        sd = (sum((v - m) ** 2 for v in x) / (len(x) - 1)) ** 0.5 if len(x) > 1 else 0.0
        row = {"env": rows[0]["env"], "method": method, "seed": seed, "condition": cond,
               "noise": rows[0]["noise"], "std": rows[0]["std"], "episodes": len(x),
               "return_mean": round(m, 3), "return_sd": round(sd, 3)}
        if rows[0].get("mass_scale"):  # (the evaluation's CSV has the columns, empty off the grid)
            row.update(mass_scale=rows[0]["mass_scale"], friction_scale=rows[0]["friction_scale"])
        out.append(row)
    return out


def training_cost(env: str, method: str) -> dict | None:
    """A trained group's measured cost from its seed 0's ``time/group_fps`` log (the group's
    aggregate frames per second of each batch): batches, frames, wall time of the batches (setup
    and checkpoint writes excluded), the median and the overall aggregate rate."""
    logs = sorted(job_dir(env, method).glob("s0/logs/*/scalars/time/group_fps.csv"))
    if not logs:
        return None
    with logs[0].open() as f:
        fps = [float(r[1]) for r in csv.reader(f) if r]
    per_batch = 2048 * SEEDS  # conf/algo/ppo.yaml: 2,048 frames per batch per seed
    wall = sum(per_batch / x for x in fps)
    ordered = sorted(fps)
    return {"job": f"{env}/{method}", "batches": len(fps), "frames": per_batch * len(fps),
            "wall_s": round(wall, 1), "group_fps": round(per_batch * len(fps) / wall, 1),
            "median_batch_fps": round(ordered[len(ordered) // 2], 1)}


def _write(path: Path, rows: list[dict], fields) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def status() -> None:
    import signal

    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # `status | head` ends quietly
    for env, method in JOBS:
        d = job_dir(env, method)
        done = [name for name, flag in (("attack", attacked), ("attack_strong", attacked_strong), ("grid", gridded))
                if flag(env, method)]
        state = ("evaluated+" + "+".join(done) if done else "evaluated" if evaluated(env, method)
                 else "complete" if complete(env, method)
                 else "running" if d.with_suffix(".lock").exists() else "")
        frames = frames_done(env, method) if d.exists() else [0] * SEEDS
        print(f"{env:16s} {method:13s} {state:9s} frames per seed {min(frames):>9,d}..{max(frames):>9,d}")


#: per seed, what a finished group keeps (experiments/state/README.md: the policy, summaries, curves)
KEEP_LOGS = ("train/episode_return.csv", "eval/return_mean.csv", "time/group_fps.csv", "adversary/kl.csv",
             "adversary/beta.csv")


def final(env: str, method: str, collected: set[tuple[str, str, str]]) -> bool:
    """Whether a group has run every phase (evaluate, both attacks, grid) and the tidy CSV holds its
    evaluation's and attacks' rows (``collected``: its ``(env, method, condition)`` triples): then its
    results are all in the committed CSVs, and by experiments/state/README.md its state goes."""
    if not (evaluated(env, method) and gridded(env, method) and all(done(env, method) for _, done, _ in ATTACKS.values())):
        return False
    with (eval_dir(env, method) / "episodes.csv").open() as f:
        evaluation = {(r["env"], r["condition"]) for r in csv.DictReader(f)}
    env_ids = {e for e, _ in evaluation}
    wanted = evaluation | {(e, cond) for e in env_ids for _, _, cond in ATTACKS.values()}
    return bool(evaluation) and all((e, method, c) in collected for e, c in wanted)


def save_state(include_running: bool, min_fraction: float = 0.0) -> None:
    """Copies each job's state into ``experiments/state/mujoco``: a :func:`final` group's is removed
    (run ``collect`` first: its rows must be in the tidy CSV), a finished group's policies
    (:func:`~torchrl_tg.training.checkpoint.policy_checkpoint`: actor and normaliser only), a group in progress (with ``include_running``, and at least ``min_fraction``
    of its frames done) with the full ``last.pt`` of each seed so that it resumes exactly; for both,
    the index, summaries, markers, the stored config and the logs in :data:`KEEP_LOGS` (a restored
    group that continues logs every metric again from there on)."""
    import torch

    sys.path.insert(0, str(ROOT))
    from torchrl_tg.training.checkpoint import policy_checkpoint

    collected = set()
    if EPISODES_CSV.is_file():
        with EPISODES_CSV.open() as f:
            collected = {(r["env"], r["method"], r["condition"]) for r in csv.DictReader(f)}
    for env, method in JOBS:
        src = job_dir(env, method)
        if not (src / "s0").is_dir():
            continue
        if final(env, method, collected):
            # the commit must hold the finished policies, not an earlier save of the group in progress
            commit = _last_commit(STATE / env / method) if _policies_only(STATE / env / method) else None
            if commit is not None or f"{env}/{method}" in _finals():
                if commit is not None:
                    _write_finals({**_finals(), f"{env}/{method}": commit})
                shutil.rmtree(STATE / env / method, ignore_errors=True)
                print(f"final {env}/{method}: every phase collected into {EPISODES_CSV.name}; its state is "
                      f"not kept (at {_finals()[f'{env}/{method}'][:12]})")
                continue
        done = complete(env, method)
        if not done and (not include_running or min(frames_done(env, method)) < min_fraction * frames_of(method)):
            continue
        dst = STATE / env / method
        shutil.rmtree(dst, ignore_errors=True)
        dst.mkdir(parents=True)
        for name in ("seed_group.json",):
            if (src / name).is_file():
                shutil.copy2(src / name, dst / name)
        for s in range(SEEDS):
            a, b = src / f"s{s}", dst / f"s{s}"
            if not a.is_dir():
                continue
            for rel in ("summary.json", "PREEMPTED", ".hydra/config.yaml"):
                if (a / rel).is_file():
                    (b / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(a / rel, b / rel)
            for scalars in a.glob("logs/*/scalars"):  # the curves the results read (the rest is not kept)
                for rel in KEEP_LOGS:
                    if (scalars / rel).is_file():
                        out = b / scalars.relative_to(a) / rel
                        out.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(scalars / rel, out)
            pt = a / "checkpoints" / "last.pt"
            if pt.is_file():
                (b / "checkpoints").mkdir(parents=True, exist_ok=True)
                payload = torch.load(pt, weights_only=True, map_location="cpu")
                if done:
                    payload = policy_checkpoint(payload)
                torch.save(payload, b / "checkpoints" / "last.pt")
        print(f"saved {env}/{method} ({'finished: policies' if done else 'in progress: full state'})")


def _policies_only(folder: Path) -> bool:
    """Whether every checkpoint saved in ``folder`` is a finished group's policy
    (:func:`~torchrl_tg.training.checkpoint.policy_checkpoint` marks it ``policy_only``)."""
    import torch

    return all(torch.load(p, weights_only=True, map_location="cpu").get("extra", {}).get("policy_only")
               for p in folder.glob("s*/checkpoints/last.pt"))


def _finals() -> dict[str, str]:
    return json.loads(FINAL.read_text()) if FINAL.is_file() else {}


def _write_finals(finals: dict[str, str]) -> None:
    FINAL.parent.mkdir(parents=True, exist_ok=True)
    FINAL.write_text(json.dumps(dict(sorted(finals.items())), indent=1) + "\n")


def _last_commit(path: Path) -> str | None:
    """The last commit whose tree holds ``path`` as it is now (``None`` if it is not committed as is)."""
    if not path.is_dir():
        return None
    rel = path.relative_to(ROOT)
    git = ["git", "-C", str(ROOT)]
    changed = subprocess.run([*git, "status", "--porcelain", "--", str(rel)], capture_output=True, text=True)
    commit = subprocess.run([*git, "log", "-1", "--format=%H", "--", str(rel)], capture_output=True, text=True)
    if changed.returncode or changed.stdout.strip() or commit.returncode or not commit.stdout.strip():
        return None
    return commit.stdout.strip()


def restore_state() -> None:
    """Copies saved jobs back to ``RUNS`` where a job's folder is missing or behind the saved one; a
    :data:`FINAL` group's from the commit that last held it."""
    import io
    import tarfile
    import tempfile

    for group, commit in _finals().items():
        env, method = group.split("/")
        if (STATE / env / method).is_dir() or job_dir(env, method).exists():
            continue
        rel = (STATE / env / method).relative_to(ROOT)
        with tempfile.TemporaryDirectory() as tmp:
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, str(rel)], capture_output=True,
                                     check=True).stdout
            with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
                tar.extractall(tmp, filter="data")
            shutil.copytree(Path(tmp) / rel, job_dir(env, method))
        print(f"restored {env}/{method} from {commit[:12]} (final: its phases are skipped)")
    for env, method in JOBS:
        src = STATE / env / method
        if not src.is_dir():
            continue
        dst = job_dir(env, method)
        saved = _saved_frames(src)
        if dst.exists() and min(frames_done(env, method)) >= saved:
            continue
        shutil.rmtree(dst, ignore_errors=True)
        shutil.copytree(src, dst)
        print(f"restored {env}/{method} ({saved:,} frames per seed)")


def _saved_frames(folder: Path) -> int:
    import torch

    frames = [int(torch.load(p, weights_only=True, map_location="cpu")["frames"])
              for p in folder.glob("s*/checkpoints/last.pt")]
    return min(frames) if len(frames) == SEEDS else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--worker", type=int, default=0)
    t.add_argument("--workers", type=int, default=1)
    t.add_argument("--only", nargs="*", help="envs or methods to restrict to")
    sub.add_parser("status")
    s = sub.add_parser("save-state")
    s.add_argument("--include-running", action="store_true", help="also groups in progress (full checkpoints)")
    s.add_argument("--min-fraction", type=float, default=0.0,
                   help="with --include-running: only groups with at least this fraction of their frames")
    sub.add_parser("restore-state")
    for phase in PHASES:
        e = sub.add_parser(phase)
        e.add_argument("--wait", action="store_true", help="keep waiting for groups not ready yet")
    sub.add_parser("collect")
    a = p.parse_args(argv)
    if a.cmd == "train":
        train(a.worker, a.workers, a.only)
    elif a.cmd == "status":
        status()
    elif a.cmd == "save-state":
        save_state(a.include_running, a.min_fraction)
    elif a.cmd in PHASES:
        run_phase(a.cmd, a.wait)
    elif a.cmd == "collect":
        collect()
    else:
        restore_state()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
