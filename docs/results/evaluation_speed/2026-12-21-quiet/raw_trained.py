"""Raw single-env ``env.step`` CPU cost under random actions vs on a trained agent's own trajectory.

The benchmark's raw rate steps one env with random actions; the group evaluation steps the trained
agents' trajectories, whose physics (contacts, how often episodes end) differ. Here one process
rotates, in 9 rounds: (a) random actions, (a') random actions with (b)'s policy call and noise
write between the steps (their results unused: the cache pollution without the trajectories), (b) trained agent ``s0``'s deterministic actions
with Gaussian velocity noise std 0.01 added to ``qvel`` after each step (as the evaluation). Only
the ``env.step`` calls are timed (``time.process_time`` around each), so the policy and the noise
are outside both numbers. Episode resets are outside the timer in both.
"""
import sys, time, statistics
import numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
from torchrl_tg.evaluation.runs import load_run
from torchrl_tg.evaluation.group_episodes import _policy

run, env_id, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
actor = load_run(run).models.actor
pol = _policy(actor)
env_r, env_t = gym.make(env_id), gym.make(env_id)
rng = np.random.default_rng(0)
env_r.reset(seed=0); env_r.action_space.seed(0)
obs, _ = env_t.reset(seed=0)
nv = env_t.unwrapped.model.nv
seed = [1]
clock = time.process_time
def random_round():
    t = 0.0
    for _ in range(steps):
        a = env_r.action_space.sample()
        c = clock(); _, _, te, tr, _ = env_r.step(a); t += clock() - c
        if te or tr:
            env_r.reset()
    return t / steps * 1e6
def random_busy_round():
    """Random actions, with the trained round's policy call and noise write between the steps
    (their results unused): the cache pollution of (b) without its trajectories."""
    t = 0.0
    o = np.zeros(env_r.observation_space.shape, np.float32)
    for _ in range(steps):
        with torch.no_grad():
            pol(torch.as_tensor(o, dtype=torch.float32)[None])
        a = env_r.action_space.sample()
        c = clock(); o, _, te, tr, _ = env_r.step(a); t += clock() - c
        d = env_r.unwrapped.data
        d.qvel[:] = d.qvel + rng.normal(0, 0.01, nv)
        o = env_r.unwrapped._get_obs()
        if te or tr:
            o, _ = env_r.reset()
    return t / steps * 1e6
def trained_round():
    global obs
    t = 0.0; lengths = []
    n = 0
    for _ in range(steps):
        with torch.no_grad():
            a = pol(torch.as_tensor(obs, dtype=torch.float32)[None])["action"][0].clamp(-1, 1).numpy()
        c = clock(); obs, _, te, tr, _ = env_t.step(a); t += clock() - c
        n += 1
        d = env_t.unwrapped.data
        d.qvel[:] = d.qvel + rng.normal(0, 0.01, nv)
        obs = env_t.unwrapped._get_obs()
        if te or tr:
            lengths.append(n); n = 0
            obs, _ = env_t.reset(seed=seed[0]); seed[0] += 1
    return t / steps * 1e6, lengths
rand, busy, trained, lens = [], [], [], []
for k in range(9):
    for arm in ("rtb", "tbr", "brt")[k % 3]:
        if arm == "r":
            rand.append(random_round())
        elif arm == "b":
            busy.append(random_busy_round())
        else:
            u, l = trained_round(); trained.append(u); lens += l
m = statistics.median
print(f"{env_id}: env.step CPU us (median of 9 rotated rounds of {steps} steps): random actions {m(rand):.2f}, "
      f"random with the policy call and noise between steps {m(busy):.2f}, trained trajectory {m(trained):.2f}; "
      f"trained / random {m(trained) / m(rand):.3f}, trained / random-busy {m(trained) / m(busy):.3f}; "
      f"trained episode lengths {lens[:6]}")
