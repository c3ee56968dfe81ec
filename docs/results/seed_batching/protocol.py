"""The thesis's MuJoCo protocol (6 envs x 4 methods x 15 seeds x 3M frames) on 16 cores, from results.json.

    python docs/results/seed_batching/protocol.py [RESULTS_JSON ...]   (rows of all files are merged)

Assumptions (printed with the numbers): one process per core with one torch thread, so a core's
rate is the measured frames per CPU-second; the four other MuJoCo envs cost like the mean of
Hopper and HalfCheetah (time per frame averaged); DR-G PPO and DR-U PPO cost like PPO (same
networks, a different noise draw); TG-PPO is the measured tg_ppo; a group of 15 seeds runs at the
measured S=16 per-core rate (rates grow with S, so slightly optimistic for 15); jobs are packed
perfectly onto the 16 cores (the lower bound), and also as the natural 24 jobs of 15 seeds (two
waves on 16 cores).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

FRAMES = 3_000_000
SEEDS = 15
ENVS = 6
CORES = 16
#: quiet-machine single-run rates (frames/s, one core), docs/results/throughput.md (1 env x 2048)
QUIET_SINGLE = {("hopper", "ppo"): 1441, ("hopper", "tg_ppo"): 1392,
                ("halfcheetah", "ppo"): 1517, ("halfcheetah", "tg_ppo"): 1311}


def hours(rate: dict[tuple[str, str], float], envs: list[str]) -> tuple[float, float]:
    """(ideal hours on CORES cores, hours as 24 jobs of 15 seeds in two waves)."""
    per_frame = {a: sum(1.0 / rate[(e, a)] for e in envs) / len(envs) for a in ("ppo", "tg_ppo")}
    core_s = ENVS * SEEDS * FRAMES * (3 * per_frame["ppo"] + per_frame["tg_ppo"])
    job = {a: SEEDS * FRAMES * per_frame[a] for a in per_frame}  # one group of 15 seeds, one core
    # 24 jobs (18 PPO-like, 6 TG-PPO) on 16 cores: longest-first, two waves
    jobs = sorted([job["tg_ppo"]] * ENVS + [job["ppo"]] * (3 * ENVS), reverse=True)
    cores = [0.0] * CORES
    for j in jobs:
        cores[cores.index(min(cores))] += j
    return core_s / CORES / 3600, max(cores) / 3600


def main(*paths: str) -> None:
    rows = [r for p in (paths or ("docs/results/seed_batching/results.json",))
            for r in json.loads(Path(p).read_text())["rows"]]
    by = {(r["env"], r["algo"], r["S"]): r for r in rows}
    envs = sorted({e for e, a, S in by if (e, "ppo", 1) in by and (e, "tg_ppo", 16) in by and (e, "ppo", 16) in by
                   and (e, "tg_ppo", 1) in by})
    if not envs:
        raise SystemExit("results.json lacks S=1 and S=16 rows for ppo and tg_ppo")
    single = {(e, a): by[(e, a, 1)]["fps_per_core"] for e in envs for a in ("ppo", "tg_ppo")}
    group = {(e, a): by[(e, a, 16)]["fps_per_core"] for e in envs for a in ("ppo", "tg_ppo")}
    gain = {k: group[k] / single[k] for k in single}
    print(f"envs measured: {envs}; total frames {ENVS * 4 * SEEDS * FRAMES:.3g}")
    for label, rate in (("measured here, separate processes (S=1)", single), ("measured here, S=16 groups", group),
                        ("quiet machine, separate processes (throughput.md)", {k: QUIET_SINGLE[k] for k in single}),
                        ("quiet machine x measured S=16 gain", {k: QUIET_SINGLE[k] * gain[k] for k in single})):
        ideal, waves = hours(rate, envs)
        rates = ", ".join(f"{e}/{a} {v:.0f}" for (e, a), v in sorted(rate.items()))
        print(f"- {label} (frames/s per core: {rates}): {ideal:.1f} h ideal packing, {waves:.1f} h as 24 jobs")
    print("S=16 gains: " + ", ".join(f"{e}/{a} {g:.2f}x" for (e, a), g in sorted(gain.items())))


if __name__ == "__main__":
    main(*sys.argv[1:])
