"""Per env-step CPU cost of the parts of the group path's step on N HalfCheetah-v4 envs, vs raw env.step."""
import sys, time, statistics
import numpy as np, torch, gymnasium as gym, mujoco
torch.set_num_threads(1)
from torchrl_tg.envs.batched_step import BatchedMujocoStep
from torchrl_tg.envs.noise import draw_velocity_noise_rows, noise_scales
env_id = sys.argv[1] if len(sys.argv) > 1 else "HalfCheetah-v4"
N = int(sys.argv[2]) if len(sys.argv) > 2 else 128
envs = [gym.make(env_id) for _ in range(N)]
for i, e in enumerate(envs):
    e.reset(seed=i); e.step(np.zeros(e.action_space.shape, np.float32))
st = BatchedMujocoStep.for_envs(envs, share_models=True)
assert st is not None and st.ready(), "not ready"
nu = envs[0].action_space.shape[0]
rng = np.random.default_rng(0)
acts = rng.uniform(-1, 1, (1000, N, nu)).astype(np.float32)
obs = np.zeros((N, envs[0].observation_space.shape[0]), np.float32)
std, hw = noise_scales(0.01)
D = envs[0].unwrapped.model.nv
gens = [torch.Generator().manual_seed(i) for i in range(N)]
draw = torch.empty((N, D)); rows = list(draw.unbind(0))
allrows = np.arange(N)
raw = gym.make(env_id); raw.reset(seed=0)
k = [0]
def bare():
    a = acts[k[0] % 1000]; k[0] += 1
    fs, step, rne = st._frame_skip, mujoco.mj_step, mujoco.mj_rnePostConstraint
    for i, (m, d, ctrl, q, v) in enumerate(st._per_env):
        ctrl[:] = a[i]; step(m, d, nstep=fs); rne(m, d)
def simulate():
    st._simulate(acts[k[0] % 1000]); k[0] += 1
def step():
    st.step(acts[k[0] % 1000], obs); k[0] += 1
def noise():
    draw_velocity_noise_rows("gaussian", std, hw, rows, gens, draw)
def perturb():
    st.perturb(allrows, None, draw.numpy() * 0, obs)
def rawstep():
    for _ in range(N):
        _, _, te, tr, _ = raw.step(acts[k[0] % 1000][0]); k[0] += 1
        if te or tr: raw.reset()
parts = dict(bare=bare, simulate=simulate, step=step, noise=noise, perturb=perturb, raw=rawstep)
res = {p: [] for p in parts}
for rep in range(int(sys.argv[3]) if len(sys.argv) > 3 else 6):
    order = list(parts)[rep % len(parts):] + list(parts)[:rep % len(parts)]
    for p in order:
        f = parts[p]
        c = time.process_time()
        for _ in range(100): f()
        res[p].append((time.process_time() - c) / (100 * N) * 1e6)
for p, v in res.items():
    print(f"{p:9s} us per env-step (CPU): median {statistics.median(v):7.2f}  reps {[round(x,1) for x in v]}")
