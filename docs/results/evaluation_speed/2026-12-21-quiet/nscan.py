"""Bare mj_step(nstep=fs)+rne CPU us per env-step over N envs sharing one model (BatchedMujocoStep's
pool), N = 1..128, rotated; each env kept alive by resets. The cache cost of cycling N envs' data."""
import sys, time, statistics
import numpy as np, gymnasium as gym, mujoco
sys.path.insert(0, "/work/main")
from torchrl_tg.envs.batched_step import BatchedMujocoStep
env_id = sys.argv[1]
Ns = [1, 8, 32, 128]
pools = {}
for N in Ns:
    envs = [gym.make(env_id) for _ in range(N)]
    for i, e in enumerate(envs):
        e.reset(seed=i); e.step(np.zeros(e.action_space.shape, np.float32))
    st = BatchedMujocoStep.for_envs(envs, share_models=True)
    pools[N] = (envs, st)
rng = np.random.default_rng(0)
res = {N: [] for N in Ns}
step, rne = mujoco.mj_step, mujoco.mj_rnePostConstraint
for k in range(12):
    order = Ns[k % 4:] + Ns[:k % 4]
    for N in order:
        envs, st = pools[N]
        fs = st._frame_skip
        total = 0
        c = time.process_time()
        while total < 2048:
            a = rng.uniform(-1, 1, (N, envs[0].action_space.shape[0]))
            for i, (m, d, ctrl, q, v) in enumerate(st._per_env):
                ctrl[:] = a[i]; step(m, d, nstep=fs); rne(m, d)
            total += N
        res[N].append((time.process_time() - c) / total * 1e6)
        for i, e in enumerate(envs):
            if not e.unwrapped.is_healthy if hasattr(e.unwrapped, "is_healthy") else False:
                e.reset(seed=10000 + k * 1000 + i)
m = statistics.median
print(env_id, {N: round(m(v), 2) for N, v in res.items()})
