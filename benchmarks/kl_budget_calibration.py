"""KL-budget calibration: does ``adversary.kl_target`` hold the adversary's per-step KL on target?

TG-PPO on Hopper-v5 (training noise std 0.01), 300k frames, ``adversary.kl_target`` in
{0.003, 0.01, 0.03, 0.1} nats per step (summed over the 6 velocity dimensions), 2 seeds each, all
other settings the defaults of the time (nominal collection, no ratio clip, ``kl_lr=1e-3``, initial
beta 1; the estimator is passed explicitly, so resuming is unaffected by later default changes).
For each run it reads the per-batch ``adversary/`` diagnostics from the CSV logs and reports the
achieved mean KL over the second half of training (``adversary/kl_mean``: mean over the batch's
visited, non-done steps, at the adversary that collected-and-estimated the batch), its ratio to the
target, the median beta over the second half, the horizon ESS, and the agent's own estimate of its
return under p vs p~ (``adversary/return_*``), plus the final deterministic evaluation.

Resumable: each run lives in ``outputs/kl_budget/<name>/``; a run with a complete ``summary.json``
is skipped, a run with a checkpoint resumes from it. The seeds of a target train as one seed-vectorised
group (``num_seeds``; one folder per seed). At most ``--jobs`` (default 4) groups train
at once (subprocesses). After every finished run the table (``results.csv``, ``results.json``) and
the figure (``calibration.png``: KL and beta trajectories per target) under
``docs/results/kl_budget/`` are rewritten, so partial results are always on disk.

Usage::

    nohup nice -n 10 .venv/bin/python benchmarks/kl_budget_calibration.py > /tmp/kl_calib.log 2>&1 &
    .venv/bin/python benchmarks/kl_budget_calibration.py --report      # table + figure only
    .venv/bin/python benchmarks/kl_budget_calibration.py --targets 0.01 --seeds 0 --frames 20000
    .venv/bin/python benchmarks/kl_budget_calibration.py --seeds 0 --stop-after 30000   # a first pass
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "outputs" / "kl_budget"
RESULTS = ROOT / "docs" / "results" / "kl_budget"
TARGETS = (0.003, 0.01, 0.03, 0.1)
SEEDS = (0, 1)
FRAMES = 300_000


#: the estimator each budget is run with under ``--recommended`` (docs/method.md, "Stable at larger
#: budgets"): none needed up to 0.01; the per-step clip of ``recommended_ratio_clip`` at 0.03;
#: adversarial collection at 0.1, where no clip keeps the nominal-collection ESS usable.
RECOMMENDED = {0.03: ["adversary.ratio_clip=1.5"], 0.1: ["adversary.collection=adversarial"]}


def estimator(target: float, recommended: bool, extra: list[str] = ()) -> str:
    """The estimator a target's runs used, for tables and legends."""
    opts = [*(RECOMMENDED.get(target, []) if recommended else []), *extra]
    return ", ".join(o.removeprefix("adversary.") for o in opts) or "nominal, no clip"


def group_name(target: float, tag: str = "") -> str:
    return f"tg_ppo_hopper_kl{target:g}{tag}"


def run_dir(target: float, seed: int, tag: str = "") -> Path:
    """One seed's run folder: the seeds of a target train together (``num_seeds``), one folder each."""
    from torchrl_tg.run_folder import seed_dirname

    return RUNS / group_name(target, tag) / seed_dirname(seed)


def overrides(target: float, seeds: list[int], frames: int, extra: list[str], tag: str = "") -> list[str]:
    if list(seeds) != list(range(min(seeds), min(seeds) + len(seeds))):
        raise SystemExit(f"--seeds must be consecutive (one seed-vectorised group), got {seeds}")
    # the estimator is spelt out (nominal collection, no clip, unless `extra` says otherwise), so a
    # run resumes with the settings it started with whatever the package defaults are by then
    estimator_opts = {"adversary.collection": "nominal", "adversary.ratio_clip": "null"}
    estimator_opts.update(o.split("=", 1) for o in extra)
    return [
        "env=hopper", "algo=tg_ppo", "env.noise.std=0.01", f"adversary.kl_target={target}",
        f"seed={min(seeds)}", f"num_seeds={len(seeds)}", f"collector.total_frames={frames}", "logger=csv",
        "logger.progress_bar=false", f"run_name={group_name(target, tag)}",
        *(f"{k}={v}" for k, v in estimator_opts.items()),
    ]


def train_one(out_dir: str, overrides_json: str) -> None:
    """The child process: one seed group (resumed from its checkpoints if it has them)."""
    from torchrl_tg.run_folder import seed_dirname
    from torchrl_tg.training.config import compose_config
    from torchrl_tg.training.job import run
    from torchrl_tg.training.seeds import seed_list

    ovr = json.loads(overrides_json)
    cfg = compose_config(ovr)
    if all((Path(out_dir) / seed_dirname(s) / "checkpoints" / "last.pt").is_file() for s in seed_list(cfg)):
        cfg = compose_config([*ovr, f"resume={out_dir}"])
    run(cfg, out_dir)


def _complete(out_dir: Path, stop_after: int | None = None) -> bool:
    """The run is complete (or, with ``stop_after``, has reached that many frames)."""
    p = out_dir / "summary.json"
    if not p.is_file():
        return False
    summary = json.loads(p.read_text())
    if summary.get("status") == "complete":
        return True
    return stop_after is not None and summary.get("frames", 0) >= stop_after


def _series(out_dir: Path, name: str) -> list[tuple[int, float]]:
    files = list(out_dir.glob(f"logs/*/scalars/{name}.csv"))
    if not files:
        return []
    rows = []
    with open(files[0]) as f:
        for line in csv.reader(f):
            if len(line) == 2:
                rows.append((int(float(line[0])), float(line[1])))
    return rows


def _second_half(series: list[tuple[int, float]], frames: int) -> list[float]:
    return [v for s, v in series if s > frames // 2]


def summarise(targets, seeds, frames, tag: str = "", recommended: bool = False, extra=()) -> list[dict]:
    rows = []
    for target in targets:
        for seed in seeds:
            d = run_dir(target, seed, tag)
            kl = _series(d, "adversary/kl_mean")
            if not kl:
                continue
            done = _complete(d)
            last = kl[-1][0]
            reached = frames if done else last  # a partial run: the second half of what it did
            half = _second_half(kl, reached)

            def med(name, d=d, reached=reached):
                vals = _second_half(_series(d, name), reached)
                return statistics.median(vals) if vals else None

            def mean(name, d=d, reached=reached):
                vals = _second_half(_series(d, name), reached)
                return statistics.fmean(vals) if vals else None

            ev = _series(d, "eval/return_mean")
            kl_achieved = statistics.fmean(half) if half else None
            rows.append({
                "kl_target": target, "estimator": estimator(target, recommended, extra), "seed": seed, "status": "complete" if done else f"partial ({last} frames)",
                "kl_mean_2nd_half": kl_achieved,
                "kl_ratio_to_target": kl_achieved / target if kl_achieved is not None else None,
                # the median over batches is robust to the runaway bursts the mean is dominated by
                "kl_batch_median_2nd_half": statistics.median(half) if half else None,
                "bursts_over_10x_target": sum(v > 10 * target for _, v in kl),
                "kl_p90_2nd_half": mean("adversary/kl_p90"),
                "beta_median_2nd_half": med("adversary/beta"),
                "ess_horizon_median_2nd_half": med("adversary/ess_horizon"),
                "shift_sigma_abs_2nd_half": mean("adversary/shift_sigma_abs"),
                "return_nominal_2nd_half": mean("adversary/return_nominal"),
                "return_adversarial_2nd_half": mean("adversary/return_adversarial"),
                "eval_return_final": ev[-1][1] if ev else None,
            })
    return rows


def report(targets, seeds, frames, command: str, tag: str = "", recommended: bool = False, extra=()) -> list[dict]:
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = summarise(targets, seeds, frames, tag, recommended, extra)
    if rows:
        with open(RESULTS / f"results{tag}.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    (RESULTS / f"results{tag}.json").write_text(json.dumps(
        {"command": command, "frames": frames, "targets": list(targets), "seeds": list(seeds), "runs": rows},
        indent=2))
    _figure(targets, seeds, frames, tag, recommended, extra)
    return rows


#: the third panel: the adversary's size in the noise's own units (the ESS, the earlier panel, is 1
#: under adversarial collection; it stays in the table)
PANEL3 = "adversary/shift_sigma_abs"


def _figure(targets, seeds, frames, tag: str = "", recommended: bool = False, extra=()) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        return
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    estimators = {estimator(t, recommended, extra) for t in targets}
    shared = len(estimators) == 1  # one estimator for every target: named in the title
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    reached = 0
    for i, target in enumerate(targets):
        c = colors[i % len(colors)]
        for seed in seeds:
            d = run_dir(target, seed, tag)
            label = (f"target {target:g}" + ("" if shared else f" ({estimator(target, recommended, extra)})")
                     if seed == seeds[0] else None)
            for ax, name in zip(axes, ("adversary/kl_mean", "adversary/beta", PANEL3)):
                s = _series(d, name)
                if s:
                    reached = max(reached, s[-1][0])
                    ax.plot([x for x, _ in s], [y for _, y in s], color=c, alpha=0.8, lw=1,
                            ls="-" if seed == seeds[0] else "--", label=label if ax is axes[0] else None)
        axes[0].axhline(target, color=c, ls=":", lw=1)
    axes[0].set(yscale="log", ylabel="mean KL per step (nats)", title="achieved KL (dotted: targets)")
    axes[1].set(yscale="log", ylabel="beta", title="beta (dual ascent)")
    axes[2].set(ylabel="mean |noise shift| (sigma)", title="the adversary's mean shift per velocity dim")
    from matplotlib.ticker import FuncFormatter

    from torchrl_tg.evaluation.figures import frames_formatter

    for ax in axes:
        ax.set_xlabel("frames")
        ax.xaxis.set_major_formatter(FuncFormatter(frames_formatter))
        if reached >= frames:  # the second half the table averages over (complete runs)
            ax.axvline(frames // 2, color="grey", lw=0.5)
    fig.suptitle("TG-PPO, Hopper-v5, std 0.01: adversary.kl_target calibration (solid seed 0, dashed seed 1)"
                 + (f"; {next(iter(estimators))}" if shared else ""))
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=len(targets) if shared else 2,
               fontsize=9)
    fig.savefig(RESULTS / f"calibration{tag}.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--targets", type=float, nargs="+", default=list(TARGETS))
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    ap.add_argument("--frames", type=int, default=FRAMES)
    ap.add_argument("--jobs", type=int, default=4, help="seed groups (one per target) trained at once")
    ap.add_argument("--stop-after", type=int, default=None,
                    help="stop every run at this many frames (checkpointed; a later call without it resumes)")
    ap.add_argument("--report", action="store_true", help="only rewrite the table and the figure")
    ap.add_argument("--extra", nargs="*", default=[], help="more Hydra overrides for every run")
    ap.add_argument("--tag", default="", help="suffix of run and result names (for variants)")
    ap.add_argument("--recommended", action="store_true",
                    help="run each target with its recommended estimator (RECOMMENDED: clip at 0.03, "
                         "adversarial collection at 0.1)")
    ap.add_argument("--_child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._child:
        train_one(*args._child)
        return 0
    command = "python benchmarks/kl_budget_calibration.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.report:
        report(args.targets, args.seeds, args.frames, command, args.tag, args.recommended, args.extra)
        return 0
    pending = []
    for target in args.targets:
        d = RUNS / group_name(target, args.tag)
        if all(_complete(run_dir(target, s, args.tag), args.stop_after) for s in args.seeds):
            print(f"skip {d.name} (complete)", flush=True)
            continue
        extra = [*RECOMMENDED.get(target, []), *args.extra] if args.recommended else args.extra
        ovr = overrides(target, args.seeds, args.frames, extra, args.tag)
        if args.stop_after is not None:
            ovr.append(f"stop_after_frames={args.stop_after}")
        pending.append((d, ovr))
    running: list[tuple[subprocess.Popen, Path, float]] = []
    while pending or running:
        while pending and len(running) < args.jobs:
            d, ovr = pending.pop(0)
            d.mkdir(parents=True, exist_ok=True)
            log = open(d / "train.log", "a")
            p = subprocess.Popen([sys.executable, __file__, "--_child", str(d), json.dumps(ovr)],
                                 stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
            running.append((p, d, time.time()))
            print(f"start {d.name} (pid {p.pid})", flush=True)
        time.sleep(10)
        for item in list(running):
            p, d, t0 = item
            if p.poll() is not None:
                running.remove(item)
                print(f"done {d.name} rc={p.returncode} in {time.time() - t0:.0f}s", flush=True)
                report(args.targets, args.seeds, args.frames, command, args.tag, args.recommended, args.extra)
    report(args.targets, args.seeds, args.frames, command, args.tag, args.recommended, args.extra)
    return 0


if __name__ == "__main__":
    sys.exit(main())
