import torch
from omegaconf import OmegaConf
from torchrl_tg.evaluation.runs import load_run
from torchrl_tg.evaluation.evaluate import run_episodes
from torchrl_tg.modules import ObservationNormalizer, make_transition_adversary
run = load_run("runs/hopper/ppo-G/s0", selection="final")
env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": 0.01}})
adv = make_transition_adversary(11, 3, 6, std=0.01, num_sigma_points=9, hidden_sizes=(64, 64), normalizer=ObservationNormalizer(11))
adv.load_state_dict(torch.load("/tmp/adv_check.pt"))
for name, src in (("nominal", None), ("attacked", adv.noise_source())):
    res = run_episodes(env_cfg, run.models.actor, list(range(1000, 1020)), max_steps=1000, noise_source=src)
    r = [x[0] for x in res]; l = [x[1] for x in res]
    print(name, "return", sum(r)/len(r), "length", sum(l)/len(l), "return/step", sum(r)/sum(l))
