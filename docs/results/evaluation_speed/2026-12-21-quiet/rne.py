"""CPU cost of mj_rnePostConstraint beside mj_step(nstep=frame_skip), N envs, fine interleaving."""
import sys, time, statistics
import numpy as np, gymnasium as gym, mujoco
env_id, N = sys.argv[1], int(sys.argv[2])
envs = [gym.make(env_id) for _ in range(N)]
for i, e in enumerate(envs):
    e.reset(seed=i)
u = [e.unwrapped for e in envs]
fs = u[0].frame_skip
rng = np.random.default_rng(0)
nu = u[0].model.nu
step, rne = mujoco.mj_step, mujoco.mj_rnePostConstraint
with_rne, without, rne_only = [], [], []
for k in range(60):
    for mode in ((0, 1, 2) if k % 2 == 0 else (2, 1, 0)):
        a = rng.uniform(-1, 1, (N, nu))
        c = time.process_time()
        for _ in range(5):
            for i in range(N):
                d = u[i].data
                d.ctrl[:] = a[i]
                if mode == 2:
                    rne(u[i].model, d)
                    continue
                step(u[i].model, d, nstep=fs)
                if mode == 0:
                    rne(u[i].model, d)
        t = (time.process_time() - c) / (5 * N) * 1e6
        (with_rne, without, rne_only)[mode].append(t)
    for i, e in enumerate(envs):  # keep states alive: reset fallen ones
        if not np.isfinite(u[i].data.qpos).all() or (hasattr(u[i], "is_healthy") and not u[i].is_healthy):
            e.reset(seed=1000 + k * N + i)
m = statistics.median
print(env_id, N, "us/env-step: step+rne", round(m(with_rne), 2), "step only", round(m(without), 2),
      "rne alone", round(m(rne_only), 2), "saving", f"{1 - m(without) / m(with_rne):.3f}")
