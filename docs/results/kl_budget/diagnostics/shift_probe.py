import torch, sys
from omegaconf import OmegaConf
from torchrl_tg.evaluation.runs import load_run
from torchrl_tg.evaluation.evaluate import run_episodes
torch.set_num_threads(1)
run = load_run("runs/hopper/ppo-G/s0", selection="final")
env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": 0.01}})
SIG = 0.01
def src(d, delta, scale=1.0):
    def f(td):
        obs = td.get("observation")
        n = torch.randn(*obs.shape[:-1], 6) * SIG * scale
        if d is not None: n[..., d] += delta * SIG
        return n
    return f
seeds = list(range(2000, 2020))
def ev(name, s):
    r = [x[0] for x in run_episodes(env_cfg, run.models.actor, seeds, max_steps=1000, noise_source=s)]
    m = sum(r)/len(r); se = (sum((x-m)**2 for x in r)/(len(r)-1)/len(r))**0.5
    print(f"{name}: {m:.0f} +- {se:.0f}", flush=True)
ev("nominal", src(None, 0))
ev("narrow x0.5", src(None, 0, 0.5))
ev("wide x2", src(None, 0, 2.0))
for d in range(6):
    for delta in (1.0, -1.0):
        ev(f"dim {d} shift {delta:+}sigma", src(d, delta))
