"""Before/after of one seed-group batch, both versions in one process, interleaved.

The "before" is another checkout's ``torchrl_tg/collectors/vector.py``, ``collectors/seeds.py`` and
``training/seeds.py``
(e.g. ``mkdir -p /tmp/base && git archive 09b0321~1 torchrl_tg | tar -x -C /tmp/base``), loaded as
separate modules; everything else (trainers, envs, losses, the fused objective) is this checkout's.
Each repetition runs one batch of the old group, then one of the new, timed with
``time.process_time`` (CPU seconds of this process, which has one torch thread), after one
warm-up batch each; the collection and update phases are compared too (the wall times the
trainer logs as ``time/collect`` and ``time/update``). On a loaded machine this keeps both versions under the same load.

    python docs/results/seed_batching/ab_inprocess.py BASE_DIR ALGO S FRAMES_PER_BATCH REPS [ENV]
"""

import importlib.util
import json
import statistics
import sys
import tempfile
import time
import warnings

warnings.filterwarnings("ignore")
import torch  # noqa: E402

from torchrl_tg.training.build import build_group  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402


def load(name: str, path: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    base, algo, S, fpb, reps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    env = sys.argv[6] if len(sys.argv) > 6 else "hopper"
    # the old group collector subclasses the old VectorCollector (its step loop): load that first
    # and let the old seeds.py import it
    old_vec = load("old_collectors_vector", f"{base}/torchrl_tg/collectors/vector.py")
    current_vec = sys.modules["torchrl_tg.collectors.vector"]
    sys.modules["torchrl_tg.collectors.vector"] = old_vec
    try:
        old_col = load("old_collectors_seeds", f"{base}/torchrl_tg/collectors/seeds.py")
    finally:
        sys.modules["torchrl_tg.collectors.vector"] = current_vec
    old_train = load("old_training_seeds", f"{base}/torchrl_tg/training/seeds.py")
    old_train.SeedGroupCollector, old_train.SeedRNG = old_col.SeedGroupCollector, old_col.SeedRNG
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector.frames_per_batch={fpb}",
                          f"collector.total_frames={fpb * (reps + 2)}", "logger=none", "logger.progress_bar=false",
                          "eval.episodes=1", "eval.max_steps=10", "eval.interval=1000000000",
                          "checkpoint_interval=1000000000", f"num_seeds={S}"])
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        old, _, _ = old_train.build_group(cfg, f"{tmp}/old")
        new, _, _ = build_group(cfg, f"{tmp}/new")
        old.step()
        new.step()
        times = {"old": [], "new": []}
        phases = {"old": [], "new": []}  # (collect, update) wall seconds of each batch, as the trainer logs them
        for _ in range(reps):
            for name, group in (("old", old), ("new", new)):
                c = time.process_time()
                metrics = group.step()[0]
                times[name].append(time.process_time() - c)
                phases[name].append((metrics["time/collect"], metrics["time/update"]))
        same = all(torch.equal(a, b) for ta, tb in zip(old.trainers, new.trainers)
                   for a, b in zip(ta._all_params, tb._all_params))
    frames = S * fpb
    ratios = [o / n for o, n in zip(times["old"], times["new"])]
    print(json.dumps({"env": env, "algo": algo, "S": S, "frames_per_batch": fpb, "reps": reps,
                      "old_fps_per_core": [frames / t for t in times["old"]],
                      "new_fps_per_core": [frames / t for t in times["new"]],
                      "new_over_old_median": statistics.median(ratios),
                      "update_old_over_new_median": statistics.median(
                          o[1] / n[1] for o, n in zip(phases["old"], phases["new"])),
                      "collect_old_over_new_median": statistics.median(
                          o[0] / n[0] for o, n in zip(phases["old"], phases["new"])),
                      "update_share_new_median": statistics.median(u / (c + u) for c, u in phases["new"]),
                      "parameters_bitwise_equal_after": same}))


if __name__ == "__main__":
    main()
