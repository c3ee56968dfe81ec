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

from torchrl_tg.training.build import build_group
from torchrl_tg.training.config import compose_config

PARTS = {
    "collection (rollout)": ("collectors/vector.py", "rollout"),
    "  batched policy call": ("collectors/seeds.py", "_policy_outputs"),
    "  noise draw (nominal, or the stacked adversary)": ("collectors/seeds.py", "_draw_noise"),
    "  the envs' batched step (BatchedMujocoStep.step)": ("envs/batched_step.py", "step"),
    "    mj_step": ("~", "<built-in method mujoco._functions.mj_step>"),
    "  the noise written into the simulators (BatchedMujocoStep.perturb)": ("envs/batched_step.py", "perturb"),
    "  resets": ("mujoco/mujoco_env.py", "reset"),
    "prepare (all seeds)": ("training/seeds.py", "prepare"),
    "  reward scaling (one recursion)": ("modules/normalization.py", "scale_together"),
    "  advantages (one GAE recursion, per-seed values)": ("training/seeds.py", "__call__"),
    "update (minibatch steps)": ("training/seeds.py", "update"),
    "  stacked objective forward": ("training/seeds.py", "losses"),
    "  backward": ("torch/_tensor.py", "backward"),
    "  Adam steps": ("optim/optimizer.py", "wrapper"),
    "  per-seed gradient clipping": ("training/seeds.py", "clip_grad_norm_"),
    "  post_optim hooks (KL budget)": ("objectives/kl_budget.py", "__call__"),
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
        key = ("/".join(fname.split("/")[-2:]), func)
        cum[key] = cum.get(key, 0.0) + stat[3]
    total = cum[("training/seeds.py", "step")]
    shares = {"total": 1.0}
    shares.update({name: round(cum.get(key, 0.0) / total, 3) for name, key in PARTS.items()})
    env_step = sum(v for (f, fn), v in cum.items() if f.endswith("_v5.py") and fn == "step")
    shares["  gymnasium env.step (envs without a batched step)"] = round(env_step / total, 3)
    print(json.dumps({"algo": algo, "S": S, "fpb": fpb, "env": env, "parts": shares}, indent=1))


if __name__ == "__main__":
    main()
