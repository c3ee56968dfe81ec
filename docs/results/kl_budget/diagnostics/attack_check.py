import sys, time, torch
from omegaconf import OmegaConf
from torchrl_tg.evaluation.runs import load_run
from torchrl_tg.evaluation.attack import AttackConfig, train_adversary
from torchrl_tg.training.factories import make_env
from torchrl_tg.training.episodes import evaluate_policy
from torchrl_tg.evaluation.evaluate import run_episodes
torch.set_num_threads(1)
run = load_run("runs/hopper/ppo-G/s0", selection="final")
env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": 0.01}})
def make_env_fn(noise_source=None):
    return make_env(env_cfg, seed=8, noise_source=noise_source)
critic = run.models.critic; rs = run.models.reward_scaler
scale = float(1 / torch.sqrt(rs.rms.var + rs.epsilon))
cfg = AttackConfig(std=0.01, beta=0.05, kl_target=0.1, frames=int(sys.argv[1]), frames_per_batch=1000, minibatch=100, seed=8, estimator=sys.argv[2])
adv, hist = train_adversary(run.models.actor, make_env_fn, cfg, critic=critic if sys.argv[3]=="warm" else None, reward_scale=scale if sys.argv[3]=="warm" else 1.0)
print("train returns", [round(h["episode_return"]) for h in hist if h["episode_return"] == h["episode_return"]])
print("kl", [round(h["kl"], 3) for h in hist])
e1 = evaluate_policy(make_env_fn(noise_source=adv.noise_source()), run.models.actor, episodes=10, max_steps=1000)
print("torchrl env path:", e1["return_mean"], e1["return_sem"])
e0 = evaluate_policy(make_env_fn(), run.models.actor, episodes=10, max_steps=1000)
print("torchrl env path nominal:", e0["return_mean"], e0["return_sem"])
r = [x[0] for x in run_episodes(env_cfg, run.models.actor, list(range(1000, 1010)), max_steps=1000, noise_source=adv.noise_source())]
print("run_episodes path:", sum(r)/len(r))
torch.save(adv.state_dict(), "/tmp/adv_check.pt")
