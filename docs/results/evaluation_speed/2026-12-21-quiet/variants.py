"""In-situ A/B of same-bits variants of the group path on a trained group (CPU s, rotated reps)."""
import sys, time, hashlib, functools
sys.path.insert(0, "/work/main/benchmarks")
import torch
torch.set_num_threads(1)
import evaluation_speed as b
import torchrl_tg.evaluation.evaluate as ev
import torchrl_tg.evaluation.group_episodes as ge
from torchrl_tg.envs.batched_step import BatchedMujocoStep
from pathlib import Path

runs = Path(sys.argv[1]); episodes = int(sys.argv[2]); reps = int(sys.argv[3])
orig_run = ge.run_group_episodes
orig_init = BatchedMujocoStep.__init__

def set_variant(name):
    ev.run_group_episodes = orig_run
    BatchedMujocoStep.__init__ = orig_init
    if name.startswith("envs"):
        ev.run_group_episodes = functools.partial(orig_run, max_envs=int(name[4:]))
    if name == "no_rne":
        def init(self, *a, **k):
            orig_init(self, *a, **k)
            self._mj_rne_post = lambda m, d: None
        BatchedMujocoStep.__init__ = init

variants = sys.argv[4].split(",")
res = {v: [] for v in variants}
for r in range(reps):
    order = variants[r % len(variants):] + variants[:r % len(variants)]
    for v in order:
        set_variant(v)
        wall, steps, csv, cpu = b.timed_evaluate(runs, episodes, True, 0.01)
        res[v].append((steps / cpu, hashlib.sha256(csv.encode()).hexdigest()[:12]))
        print(v, r, round(steps / cpu), res[v][-1][1], flush=True)
    print("raw", r, round(b.raw_rates(sys.argv[5], 20000)[1]), flush=True)
for v in variants:
    print(v, "median steps/cpu-s", sorted(x for x, _ in res[v])[len(res[v]) // 2], {h for _, h in res[v]})
