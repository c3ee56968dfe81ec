"""Throughput side by side: raw env, collectors, end-to-end PPO / TG-PPO, and SB3 PPO.

One command, one run, one machine, so the ratios are comparable even when absolute numbers drift:

- ``raw``: gymnasium stepping with random actions (1 env; 8 envs in a ``SyncVectorEnv`` with
  same-step autoreset), the floor of collection cost;
- ``collect``: TorchRL's ``Collector`` over the project's env (``make_collector(backend=single)``),
  torchrl_tg's ``VectorCollector`` (``backend=vector``) alone, plus the transition adversary computing
  the log ratios on each batch (what TG-PPO adds per batch), and with the adversary as the noise
  source (adversarial collection); all with ``NoisyVelocity`` noise (DR-G, std 0.01);
- ``train``: ``torchrl_tg.training.job.run(cfg, outdir)`` (what ``train.py`` calls) end to end for PPO and TG-PPO with each collector backend,
  ``logger=none``, one final 1-episode evaluation; frames/s is measured differentially
  (``(t(1 + K batches) - t(1 batch)) / (K batches)``), so setup and the final evaluation cancel;
  ``tg_ppo@every4`` is TG-PPO with ``adversary.update_every=4`` (the adversary steps on every 4th
  agent minibatch), reported with its ratio to PPO in the same pipeline (the adversary's overhead);
  ``ppo@unfused`` runs TorchRL's ``ClipPPOLoss`` per minibatch instead of the fused objective, so
  the four (collector, update) combinations give the before/after of both optimisations;
- ``scale``: TorchRL's ``MultiSyncCollector`` (``collector=multisync``) with ``--workers`` processes of
  4 envs each, after the start-up batch, with the scaling efficiency ``fps(w) / (w fps(1))``;
- ``sb3``: Stable-Baselines3 PPO with matched hyperparameters (CleanRL's: ``n_steps`` x ``n_envs`` =
  2048, 32 minibatches of 64, 10 epochs, lr 3e-4 annealed linearly, GAE 0.95, clip 0.2, 64-64 tanh
  MLPs, ``VecNormalize`` on observations and rewards, ``make_vec_env``), timed after one warm-up
  batch; skipped with a message when ``stable_baselines3`` is not installed (``pip install .[bench]``).

Hopper-v5 and HalfCheetah-v5 at 1 x 2048 and 8 x 256, ``--reps`` repetitions interleaved across
variants, medians reported with ratios (to SB3 for training, to raw steps/s for collection). One
torch thread. Writes ``docs/results/throughput.json`` and ``docs/results/throughput.md``.

Usage::

    python benchmarks/throughput.py                 # everything (tens of minutes on 2 cores)
    python benchmarks/throughput.py --quick         # 1 rep, fewer batches (a few minutes)
    python benchmarks/throughput.py --parts collect --envs Hopper-v5 --layouts 1x2048
    python benchmarks/throughput.py --profile       # cProfile of one batch of each collector
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import io
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

ENV_NAMES = {"Hopper-v5": "hopper", "HalfCheetah-v5": "halfcheetah"}
PARTS = ("raw", "collect", "train", "sb3", "scale")


# ------------------------------------------------------------------------------------- helpers
def compose_cfg(overrides: list[str]):
    from torchrl_tg.training.config import compose_config

    return compose_config(overrides)


def layout_overrides(n: int, frames: int = 2048) -> list[str]:
    return [f"collector.num_envs={n}", f"collector.frames_per_batch={frames}"]


@contextlib.contextmanager
def quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with contextlib.redirect_stdout(io.StringIO()):
            yield


# ----------------------------------------------------------------------------------------- raw
def bench_raw(env_id: str, n: int, steps: int) -> float:
    """Random-action env steps/s: a plain loop for 1 env, ``SyncVectorEnv`` (same-step reset) for n."""
    rng = np.random.default_rng(0)
    if n == 1:
        from env_steps import (
            bench_raw as bench_raw_single,  # the same loop as benchmarks/env_steps.py
        )

        space = gym.make(env_id).action_space
        acts = rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(np.float32)
        bench_raw_single(env_id, acts[:200])  # warm-up
        return bench_raw_single(env_id, acts)
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(env_id)] * n,
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    venv.reset(seed=0)
    for _ in range(50):  # warm-up
        venv.step(venv.action_space.sample())
    space = venv.single_action_space
    acts = rng.uniform(space.low, space.high, size=(steps // n, n, *space.shape)).astype(np.float32)
    start = time.perf_counter()
    for a in acts:
        venv.step(a)
    elapsed = time.perf_counter() - start
    venv.close()
    return (steps // n) * n / elapsed


# ------------------------------------------------------------------------------------- collect
def _models(env_key: str, n: int, algo: str = "tg_ppo"):
    from torchrl_tg.training.factories import make_env, make_models

    cfg = compose_cfg([f"env={env_key}", f"algo={algo}", *layout_overrides(n)])
    proof = make_env(cfg.env, seed=0)
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof,
                         env_batch_shape=(n,) if n > 1 else ())
    proof.close()
    return cfg, models


def bench_collect(env_key: str, n: int, variant: str, batches: int) -> float:
    """Collection frames/s over ``batches`` batches of 2048 (after one warm-up batch)."""
    from torchrl_tg.training.factories import make_collector

    cfg, models = _models(env_key, n)
    backend = "single" if variant == "torchrl" else "vector"
    cfg.collector.backend = backend
    adversary = models.adversary
    noise_source = adversary.noise_source() if variant == "vector+adversarial" else None
    collector = make_collector(cfg.collector, cfg.env, models.actor, seed=0,
                               total_frames=2048 * (batches + 1), noise_source=noise_source)
    it = iter(collector)
    next(it)
    start = time.perf_counter()
    frames = 0
    for _ in range(batches):
        batch = next(it)
        frames += batch.numel()
        if variant == "vector+ratios":
            with torch.no_grad():
                adversary(batch)  # transition logits, log ratios and KL for the whole batch
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return frames / elapsed


# --------------------------------------------------------------------------------------- train
def _algo_overrides(algo: str) -> list[str]:
    """``NAME[@everyK][@unfused][@nominal]``: ``@everyK`` sets ``adversary.update_every=K`` (the
    throughput knob), ``@unfused`` runs TorchRL's loss module per minibatch instead of the fused
    objective, ``@nominal`` collects under the nominal kernel (the thesis's transition adjustment
    sampling) instead of the adversary's."""
    name, *mods = algo.split("@")
    out = [f"algo={name}"]
    for mod in mods:
        if mod.startswith("every"):
            out.append(f"adversary.update_every={int(mod[5:])}")
        elif mod == "unfused":
            out.append("algo.fused_update=false")
        elif mod == "nominal":
            out.append("adversary.collection=nominal")
        else:
            raise ValueError(f"unknown algo modifier @{mod} in {algo!r}")
    return out


def _algo_label(algo: str) -> str:
    name, *mods = algo.split("@")
    label = {"ppo": "PPO", "tg_ppo": "TG-PPO"}.get(name, name)
    for mod in mods:
        label += {"unfused": " (TorchRL loss per minibatch)", "nominal": " (nominal collection)"}.get(
            mod, f" (adversary every {mod[5:]} steps)")
    return label


#: (env, layout, algo, backend) -> [(collection frames/s, update frames/s)] of each bench_train call:
#: the loop's own ``time/collect`` and ``time/update`` logs over the batches after the first
SPLITS: dict[tuple, list[tuple[float, float]]] = {}


def _train_seconds(env_key: str, n: int, algo: str, backend: str, n_batches: int) -> tuple[float, tuple | None]:
    from torchrl_tg.training.job import run

    cfg = compose_cfg([
        f"env={env_key}", *_algo_overrides(algo), *layout_overrides(n), f"collector.backend={backend}",
        f"collector.total_frames={2048 * n_batches}", "logger=csv", "logger.progress_bar=false",
        "eval.episodes=1", "eval.max_steps=10", "eval.interval=100000000",
        "checkpoint_interval=100000000",
    ])
    with tempfile.TemporaryDirectory() as tmp, quiet():
        start = time.perf_counter()
        run(cfg, tmp)
        seconds = time.perf_counter() - start
        split = None
        if n_batches > 1:
            phase = {}
            for name in ("collect", "update"):
                (path,) = Path(tmp).glob(f"logs/*/scalars/time/{name}.csv")
                phase[name] = [float(line.split(",")[1]) for line in path.read_text().split()[1:]]
            split = (2048 * len(phase["collect"]) / sum(phase["collect"]),
                     2048 * len(phase["update"]) / sum(phase["update"]))
        return seconds, split


def bench_train(env_key: str, n: int, algo: str, backend: str, batches: int) -> float:
    """End-to-end training frames/s, differential: (t(1 + K) - t(1)) / K batches; the collection and
    update frames/s of the K batches after the first go to :data:`SPLITS`."""
    t1, _ = _train_seconds(env_key, n, algo, backend, 1)
    tk, split = _train_seconds(env_key, n, algo, backend, 1 + batches)
    SPLITS.setdefault((env_key, n, algo, backend), []).append(split)
    return 2048 * batches / max(tk - t1, 1e-9)


# ----------------------------------------------------------------------------------- scale-out
def bench_scale(env_key: str, workers: int, batches: int) -> float:
    """TorchRL ``MultiSyncCollector`` frames/s with ``workers`` processes of 4 envs each.

    The first batch (worker start-up, 20-30 s with ``spawn``) is excluded.
    """
    from torchrl_tg.training.factories import make_collector

    cfg, models = _models(env_key, 4 * workers, algo="ppo")
    cfg.collector.backend = "multisync"
    cfg.collector.num_workers = workers
    cfg.collector.num_envs = 4
    collector = make_collector(cfg.collector, cfg.env, models.actor, seed=0,
                               total_frames=2048 * (batches + 1))
    it = iter(collector)
    next(it)
    start = time.perf_counter()
    frames = sum(next(it).numel() for _ in range(batches))
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return frames / elapsed


# ----------------------------------------------------------------------------------------- sb3
def bench_sb3(env_id: str, n: int, batches: int) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    with quiet():
        venv = VecNormalize(make_vec_env(env_id, n_envs=n, seed=0), norm_obs=True, norm_reward=True,
                            gamma=0.99)
        model = PPO(
            "MlpPolicy", venv, n_steps=2048 // n, batch_size=64, n_epochs=10,
            learning_rate=lambda frac: 3e-4 * frac, gamma=0.99, gae_lambda=0.95, clip_range=0.2,
            ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, device="cpu", seed=0, verbose=0,
            policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh),
        )
        model.learn(2048)  # warm-up: first reset, allocations
        start = time.perf_counter()
        model.learn(2048 * batches, reset_num_timesteps=False)
        elapsed = time.perf_counter() - start
        venv.close()
    return 2048 * batches / elapsed


# ------------------------------------------------------------------------------------- profile
def profile_collectors(env_key: str = "hopper", top: int = 20) -> None:
    import cProfile
    import pstats

    from torchrl_tg.training.factories import make_collector

    for backend in ("single", "vector"):
        cfg, models = _models(env_key, 1, algo="ppo")
        cfg.collector.backend = backend
        col = make_collector(cfg.collector, cfg.env, models.actor, seed=0, total_frames=3 * 2048)
        it = iter(col)
        next(it)
        prof = cProfile.Profile()
        prof.enable()
        next(it)
        prof.disable()
        print(f"\n=== cProfile, one 2048-frame batch, {env_key}, collector.backend={backend} ===")
        pstats.Stats(prof).sort_stats("cumulative").print_stats(top)
        col.shutdown()


# ---------------------------------------------------------------------------------------- main
def _median(xs):
    xs = [x for x in xs if isinstance(x, (int, float))]
    return statistics.median(xs) if xs else None


def _fmt(x, ratio=False):
    if x is None:
        return "n/a"
    return f"{x:.2f}x" if ratio else f"{x:,.0f}"


def write_markdown(results: dict, path: Path) -> str:
    lines = [
        "# Throughput (benchmarks/throughput.py)",
        "",
        f"Machine: {results['machine']}; torch threads: 1; reps: {results['reps']} (medians); "
        f"batches per measurement: {results['batches']}; generated {results['date']}.",
        "Absolute numbers move with machine load; ratios within one run are what count.",
        "",
    ]
    for env_id, by_layout in results["envs"].items():
        lines += [f"## {env_id}", ""]
        layouts = list(by_layout)
        lines.append("| measurement | " + " | ".join(layouts) + " |")
        lines.append("|---|" + "---|" * len(layouts))
        rows = {}
        for layout, res in by_layout.items():
            for name, entry in res.items():
                rows.setdefault(name, {})[layout] = entry
        for name, per in rows.items():
            cells = []
            for layout in layouts:
                e = per.get(layout)
                if e is None:
                    cells.append("")
                    continue
                if "error" in e:
                    cells.append(f"error: {e['error'][:60]}")
                    continue
                cell = _fmt(e["median"])
                if e.get("ratio_raw") is not None:
                    cell += f" ({_fmt(e['ratio_raw'], True)} raw)"
                if e.get("ratio_sb3") is not None:
                    cell += f" ({_fmt(e['ratio_sb3'], True)} SB3)"
                if e.get("ratio_ppo") is not None:
                    cell += f" ({_fmt(e['ratio_ppo'], True)} PPO)"
                if e.get("collect_fps") is not None:
                    cell += f" [collect {_fmt(e['collect_fps'])}, update {_fmt(e['update_fps'])}]"
                if e.get("scaling_efficiency") is not None:
                    cell += f" (efficiency {e['scaling_efficiency']:.0%})"
                cells.append(cell)
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "Units: raw = env steps/s; collectors and training = frames/s. Collection ratios are to raw",
        "env stepping at the same layout; training ratios are to SB3 PPO at the same layout.",
        "",
    ]
    for note in results.get("notes", []):
        lines.append(f"- {note}")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="1 rep, 2 batches per measurement")
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {PARTS}")
    p.add_argument("--envs", default="Hopper-v5,HalfCheetah-v5")
    p.add_argument("--layouts", default="1x2048,8x256", help="NUM_ENVSxSTEPS, frames must be 2048")
    p.add_argument("--algos", default="ppo,tg_ppo,tg_ppo@nominal,tg_ppo@every4,ppo@unfused",
                   help="algo names; @everyK sets adversary.update_every=K, @unfused uses "
                        "TorchRL's loss module per minibatch (the before/after of the fused update)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                   help="MultiSyncCollector worker counts for the 'scale' part")
    p.add_argument("--backends", default="vector,single", help="collector backends for training")
    p.add_argument("--reps", type=int, default=None, help="repetitions (default 3, quick 1)")
    p.add_argument("--batches", type=int, default=None, help="2048-frame batches (default 4, quick 2)")
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    p.add_argument("--profile", action="store_true", help="print a cProfile of both collectors and exit")
    args = p.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    if args.profile:
        profile_collectors()
        return
    reps = args.reps or (1 if args.quick else 3)
    batches = args.batches or (2 if args.quick else 4)
    parts = [x for x in args.parts.split(",") if x]
    unknown = set(parts) - set(PARTS)
    if unknown:
        p.error(f"unknown parts {sorted(unknown)}; choose from {PARTS}")
    layouts = []
    for spec in args.layouts.split(","):
        n, t = (int(v) for v in spec.lower().split("x"))
        if n * t != 2048:
            p.error(f"layout {spec}: num_envs x steps must be 2048 (the matched PPO batch)")
        layouts.append((n, t))
    has_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    notes = []
    if "sb3" in parts and not has_sb3:
        msg = "stable_baselines3 not installed (pip install .[bench]): SB3 rows skipped"
        print(msg)
        notes.append(msg)
        parts.remove("sb3")

    # the variants of one (env, layout) cell, run interleaved rep by rep
    def variants(env_id: str, n: int):
        key = ENV_NAMES.get(env_id, env_id)
        out = {}
        if "raw" in parts:
            out["raw gymnasium (random actions)"] = ("raw", lambda: bench_raw(env_id, n, 2048 * batches))
        if "collect" in parts:
            for name, var in (("TorchRL Collector + NoisyVelocity", "torchrl"),
                              ("VectorCollector + noise", "vector"),
                              ("VectorCollector + noise + adversary ratios", "vector+ratios"),
                              ("VectorCollector, adversary as noise source", "vector+adversarial")):
                out[name] = ("collect", functools.partial(bench_collect, key, n, var, batches))
        if "train" in parts:
            for algo in args.algos.split(","):
                for backend in args.backends.split(","):
                    out[f"{_algo_label(algo)} train.py (collector={backend})"] = (
                        "train", functools.partial(bench_train, key, n, algo, backend, batches))
        if "scale" in parts and n == 1:  # once per env: its own layout (workers x 4 envs)
            for w in args.workers:
                out[f"MultiSyncCollector, {w} worker(s) x 4 envs"] = (
                    "scale", functools.partial(bench_scale, key, w, batches))
        if "sb3" in parts:
            out["SB3 PPO (VecNormalize)"] = ("sb3", functools.partial(bench_sb3, env_id, n, batches))
        return out

    results = {
        "machine": f"{platform.node()} ({os.cpu_count()} cores, {platform.processor() or platform.machine()})",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "reps": reps, "batches": batches, "torch": torch.__version__, "envs": {}, "notes": notes,
    }
    for env_id in args.envs.split(","):
        results["envs"][env_id] = {}
        for n, t in layouts:
            cell = variants(env_id, n)
            samples: dict[str, list] = {name: [] for name in cell}
            errors: dict[str, str] = {}
            for rep in range(reps):
                for name, (_, fn) in cell.items():
                    if name in errors:
                        continue
                    try:
                        v = fn()
                    except Exception as err:  # noqa: BLE001  (report and keep going)
                        errors[name] = f"{type(err).__name__}: {err}".splitlines()[0]
                        print(f"  {env_id} {n}x{t} {name}: {errors[name]}")
                        continue
                    samples[name].append(v)
                    print(f"  {env_id} {n}x{t} rep {rep} {name}: {v:,.0f}/s", flush=True)
            res = {}
            raw = _median(samples.get("raw gymnasium (random actions)", []))
            sb3 = _median(samples.get("SB3 PPO (VecNormalize)", []))
            for name, (kind, _) in cell.items():
                if name in errors:
                    res[name] = {"error": errors[name]}
                    continue
                med = _median(samples[name])
                entry = {"kind": kind, "samples": samples[name], "median": med}
                if kind == "collect" and raw:
                    entry["ratio_raw"] = med / raw
                if kind in ("train", "sb3") and sb3:
                    entry["ratio_sb3"] = med / sb3
                split_key = getattr(cell[name][1], "args", None)
                if kind == "train" and split_key and SPLITS.get(split_key[:4]):
                    splits = [x for x in SPLITS[split_key[:4]] if x is not None]
                    entry["collect_fps"] = _median([c for c, _ in splits])
                    entry["update_fps"] = _median([u for _, u in splits])
                if kind == "train" and name.startswith("TG-PPO") and "(TorchRL loss" not in name:
                    backend = name[name.index("(collector="):]
                    ppo = _median(samples.get(f"PPO train.py {backend}", []))
                    if ppo:
                        entry["ratio_ppo"] = med / ppo  # the adversary's overhead, same pipeline
                if kind == "scale":
                    one = _median(samples.get("MultiSyncCollector, 1 worker(s) x 4 envs", []))
                    w = int(name.split(", ")[1].split(" ")[0])
                    if one:
                        entry["scaling_efficiency"] = med / (one * w)
                res[name] = entry
            results["envs"][env_id][f"{n}x{t}"] = res
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            (out / "throughput.json").write_text(json.dumps(results, indent=2))  # after every cell
            write_markdown(results, out / "throughput.md")

    print()
    print(write_markdown(results, out / "throughput.md"))
    print(f"wrote {out / 'throughput.json'} and {out / 'throughput.md'}")


if __name__ == "__main__":
    main()
