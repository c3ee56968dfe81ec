"""Where the time goes in one seed-group batch: cProfile cumulative shares of its main parts.

    python docs/results/seed_batching/where.py ALGO S FRAMES_PER_BATCH ENV

(cProfile inflates Python-heavy parts; read the shares as an ordering, not as exact fractions.)
"""

import cProfile
import json
import pstats
import sys
import tempfile
import warnings

from torchrl_tg.training.config import compose_config
from torchrl_tg.training.seeds import build_group

PARTS = {
    "collection (rollout)": ("seeds.py", "rollout"),
    "  batched policy call": ("seeds.py", "_policy_outputs"),
    "  noise draw (nominal, or the stacked adversary)": ("seeds.py", "_draw_noise"),
    "  perturb_velocity (write noise, observe)": ("noise.py", "perturb_velocity"),
    "    mj_step": ("~", "<built-in method mujoco._functions.mj_step>"),
    "prepare (reward scaling, value estimator; per seed)": ("trainer.py", "prepare"),
    "  reward scaler": ("normalization.py", "scale"),
    "update (minibatch steps)": ("seeds.py", "update"),
    "  stacked objective forward": ("seeds.py", "losses"),
    "  backward": ("_tensor.py", "backward"),
    "  Adam steps": ("optimizer.py", "wrapper"),
    "  per-seed gradient clipping": ("seeds.py", "clip_grad_norm_"),
    "  post_optim hooks (KL budget)": ("kl_budget.py", "__call__"),
}


def main() -> None:
    warnings.filterwarnings("ignore")
    algo, S, fpb, env = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector.frames_per_batch={fpb}",
                          f"collector.total_frames={fpb * 4}", "logger=none", "logger.progress_bar=false",
                          "eval.episodes=1", "eval.max_steps=10", "eval.interval=1000000000",
                          "checkpoint_interval=1000000000", f"num_seeds={S}"])
    with tempfile.TemporaryDirectory() as tmp:
        group, _, _ = build_group(cfg, tmp)
        group.step()  # warm-up
        prof = cProfile.Profile()
        prof.enable()
        group.step()
        prof.disable()
    cum: dict[tuple[str, str], float] = {}
    for (fname, _line, func), stat in pstats.Stats(prof).stats.items():
        key = (fname.split("/")[-1], func)
        cum[key] = cum.get(key, 0.0) + stat[3]
    total = cum[("seeds.py", "step")]
    shares = {"total": 1.0}
    shares.update({name: round(cum.get(key, 0.0) / total, 3) for name, key in PARTS.items()})
    env_step = sum(v for (f, fn), v in cum.items() if f.endswith("_v5.py") and fn == "step")
    shares["  gymnasium env.step (all wrappers)"] = round(env_step / total, 3)
    print(json.dumps({"algo": algo, "S": S, "fpb": fpb, "env": env, "parts": shares}, indent=1))


if __name__ == "__main__":
    main()
