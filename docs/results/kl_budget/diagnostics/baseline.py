import torch
from omegaconf import OmegaConf
from torchrl_tg.evaluation.runs import load_run
from torchrl_tg.evaluation.evaluate import run_episodes
run = load_run("runs/hopper/ppo-G/s0", selection="final")
for std in (0.01,):
    env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": std}})
    r = [x[0] for x in run_episodes(env_cfg, run.models.actor, list(range(1000, 1050)), max_steps=1000)]
    m = sum(r)/len(r); se = (sum((x-m)**2 for x in r)/(len(r)-1)/len(r))**0.5
    print(f"baseline std {std}: return {m:.0f} +- {se:.0f}", flush=True)
