import sys, time, torch, math
from omegaconf import OmegaConf
from torchrl_tg.evaluation.runs import load_run
from torchrl_tg.evaluation.attack import AttackConfig, train_adversary
from torchrl_tg.training.factories import make_env
from torchrl_tg.evaluation.evaluate import run_episodes
torch.set_num_threads(1)
est, kl, frames, warm = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "warm"
gamma, lmbda = float(sys.argv[6]), float(sys.argv[7])
si = len(sys.argv) > 8 and sys.argv[8] == "si"
episodes = int(sys.argv[5]) if len(sys.argv) > 5 else 20
run = load_run("runs/hopper/ppo-G/s0", selection="final")
env_cfg = OmegaConf.merge(run.cfg.env, {"noise": {"distribution": "gaussian", "std": 0.01}})
def make_env_fn(noise_source=None):
    return make_env(env_cfg, seed=8, noise_source=noise_source)
critic, scale = None, 1.0
if warm:
    critic = run.models.critic
    rs = run.models.reward_scaler
    scale = float(1 / torch.sqrt(rs.rms.var + rs.epsilon))
cfg = AttackConfig(std=0.01, beta=0.05, kl_target=kl, frames=frames, frames_per_batch=1000, minibatch=100, seed=8, estimator=est, gamma=gamma, lmbda=lmbda, state_independent=si)
t = time.time()
adv, hist = train_adversary(run.models.actor, make_env_fn, cfg, critic=critic, reward_scale=scale)
t1 = time.time() - t
kls = [h["kl"] for h in hist[-len(hist)//4:]]
res = run_episodes(env_cfg, run.models.actor, list(range(1000, 1000 + episodes)), max_steps=1000, noise_source=adv.noise_source())
r = [x[0] for x in res]; L = sum(x[1] for x in res)/len(res)
m = sum(r)/len(r); se = (sum((x-m)**2 for x in r)/(len(r)-1)/len(r))**0.5
print(f"{est} si={si} g={gamma} l={lmbda} kl={kl} frames={frames} warm={warm}: KL {sum(kls)/len(kls):.4f} return {m:.0f} +- {se:.0f} train {t1:.0f}s length {L:.0f}", flush=True)
