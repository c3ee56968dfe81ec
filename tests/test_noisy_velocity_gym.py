"""NoisyVelocity on real simulators: Hopper-v5 (MuJoCo) and CartPole-v1; every built-in MuJoCo table (v4, v5)."""

from __future__ import annotations

import importlib.util
import time

import numpy as np
import pytest
import torch

if importlib.util.find_spec("gymnasium") is None:
    pytest.skip("gymnasium is not installed", allow_module_level=True)

from torchrl.collectors import Collector  # noqa: E402
from torchrl.envs import GymEnv, GymWrapper, ParallelEnv, SerialEnv, TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs, step_mdp  # noqa: E402

from torchrl_tg.envs import NoisyVelocity, velocity_observation_indices  # noqa: E402

HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
ENVS = [
    pytest.param(
        "Hopper-v5", marks=pytest.mark.skipif(not HAS_MUJOCO, reason="mujoco not installed")
    ),
    "CartPole-v1",
]


def make_env(env_id="CartPole-v1", std=0.05, seed=0, **kw):
    base = GymEnv(env_id)
    base.set_seed(seed)
    return TransformedEnv(base, NoisyVelocity(std, seed=seed, **kw))


def _sim_velocity(env):
    return np.array(env.transform.adapter.get_velocity(), dtype=np.float64)


@pytest.mark.parametrize("env_id", ENVS)
def test_specs(env_id):
    env = make_env(env_id)
    check_env_specs(env)
    assert env.observation_spec["transition_noise"].shape == (len(env.transform.velocity_indices),)


@pytest.mark.parametrize("env_id", ENVS)
def test_simulator_holds_the_perturbed_state(env_id):
    std = 0.05 if env_id == "CartPole-v1" else 0.5  # Hopper: large enough to hit the clip
    env = make_env(env_id, std=std)
    t = env.transform
    idx = t.velocity_indices
    obs_idx = list(velocity_observation_indices(t.adapter, idx))
    clip = t.adapter.observation_clip
    other = [i for i in range(env.observation_spec["observation"].shape[-1]) if i not in obs_idx]
    td = env.reset()
    torch.manual_seed(0)
    n_live = 0
    for _ in range(60):
        td = env.rand_action(td)
        td = env.step(td)
        nxt = td["next"]
        obs, nominal = nxt["observation"].double(), nxt["nominal_observation"].double()
        noise = nxt["transition_noise"].double()
        vel = torch.as_tensor(_sim_velocity(env))
        if nxt["done"].item():
            assert (noise == 0).all() and torch.equal(obs, nominal)
            td = env.reset()
            continue
        n_live += 1
        # the simulator's velocity is what the emitted observation reports
        observed_vel = vel[list(idx)] if clip is None else vel[list(idx)].clamp(*clip)
        torch.testing.assert_close(obs[obs_idx], observed_vel.to(obs.dtype), atol=1e-6, rtol=0)
        # observation - nominal: the noise on velocity entries (through the env's clip), 0 elsewhere
        nominal_vel = vel[list(idx)] - noise  # unclipped velocity before the write
        expected = (
            noise if clip is None else (vel[list(idx)].clamp(*clip) - nominal_vel.clamp(*clip))
        )
        torch.testing.assert_close(obs[obs_idx] - nominal[obs_idx], expected, atol=1e-6, rtol=0)
        assert torch.equal(obs[other], nominal[other])
        td = step_mdp(td)
    assert n_live > 10


ALL_MUJOCO = [
    "Hopper-v5",
    "Walker2d-v5",
    "HalfCheetah-v5",
    "Ant-v5",
    "InvertedPendulum-v5",
    "Reacher-v5",
    "Hopper-v4",
    "Walker2d-v4",
    "HalfCheetah-v4",
    "Ant-v4",
    "InvertedPendulum-v4",
    "Reacher-v4",
]


@pytest.mark.skipif(not HAS_MUJOCO, reason="mujoco not installed")
@pytest.mark.parametrize("env_id", ALL_MUJOCO)
def test_builtin_tables(env_id):
    """Every built-in entry: noise only on its documented observation entries."""
    env = make_env(env_id, std=0.01)
    t = env.transform
    obs_idx = velocity_observation_indices(t.adapter, t.velocity_indices)
    seen = [j for j in obs_idx if j is not None]
    td = env.rollout(20, break_when_any_done=False)
    diff = td["next", "observation"] - td["next", "nominal_observation"]
    noise = td["next", "transition_noise"].double()
    cols = [k for k, j in enumerate(obs_idx) if j is not None]
    expected = noise[:, cols]
    clip = t.adapter.observation_clip
    if clip is not None:  # entries at the clip bound before or after the write are exempt
        nominal = td["next", "nominal_observation"][:, seen]
        observed = td["next", "observation"][:, seen]
        inside = (nominal.abs() < clip[1]) & (observed.abs() < clip[1])
        expected = torch.where(inside, expected, diff[:, seen])
    torch.testing.assert_close(diff[:, seen], expected, atol=1e-9, rtol=0)
    other = [i for i in range(diff.shape[-1]) if i not in seen]
    assert (diff[:, other] == 0).all()


@pytest.mark.skipif(not HAS_MUJOCO, reason="mujoco not installed")
@pytest.mark.parametrize("env_id", ALL_MUJOCO)
def test_builtin_tables_against_the_envs_own_qvel(env_id):
    """Each table row read off the env itself: write distinct values into ``data.qvel`` and see
    which entries of the env's own ``_get_obs()`` change, and to what."""
    import gymnasium as gym

    from torchrl_tg.envs import find_simulator

    env = gym.make(env_id)
    env.reset(seed=0)
    adapter, indices = find_simulator(env)
    u = env.unwrapped
    assert adapter.velocity_size == u.model.nv
    before = u._get_obs().copy()
    qvel = 0.01 * np.arange(1, u.model.nv + 1) + 0.5  # distinct, inside the +-10 clip
    u.data.qvel[:] = qvel
    after = u._get_obs()
    assert after.shape == env.observation_space.shape
    table = adapter.velocity_observation_indices
    changed = set(np.flatnonzero(after != before).tolist())
    assert changed == {j for j in table if j is not None}
    for i, j in enumerate(table):
        if j is not None:
            assert after[j] == qvel[i]
    if env_id.startswith("Reacher"):  # the target's slide joints are neither observed nor perturbed
        assert table[2:] == (None, None) and indices == (0, 1)
    else:
        assert indices == tuple(range(u.model.nv))
    env.close()


@pytest.mark.skipif(not HAS_MUJOCO, reason="mujoco not installed")
def test_mujoco_write_keeps_dynamics_of_set_state():
    """Skipping set_state's mj_forward changes nothing in the dynamics (bitwise)."""
    outs = []
    for forward in (True, False):
        env = make_env("Hopper-v5", std=0.05, seed=1)
        env.transform.adapter.forward = forward
        torch.manual_seed(0)
        outs.append(env.rollout(100, break_when_any_done=False))
    assert torch.equal(outs[0]["next", "observation"], outs[1]["next", "observation"])
    assert torch.equal(outs[0]["next", "reward"], outs[1]["next", "reward"])


def test_hopper_clip_is_reported():
    pytest.importorskip("mujoco")
    env = make_env("Hopper-v5")
    assert env.transform.adapter.observation_clip == (-10.0, 10.0)
    assert velocity_observation_indices(env.transform.adapter, range(6)) == tuple(range(5, 11))


def test_cartpole_noise_only_on_velocities_and_next_step_uses_it():
    env = make_env("CartPole-v1", std=0.05)
    td = env.rollout(50, break_when_any_done=False)
    diff = td["next", "observation"] - td["next", "nominal_observation"]
    noise = td["next", "transition_noise"]
    assert (diff[:, [0, 2]] == 0).all()
    torch.testing.assert_close(diff[:, [1, 3]], noise, atol=1e-6, rtol=0)
    done = td["next", "done"].squeeze(-1)
    assert (noise[done] == 0).all()
    assert (noise[~done] != 0).all()
    # each non-reset step starts from the previous perturbed observation
    cont = ~done[:-1]
    torch.testing.assert_close(td["observation"][1:][cont], td["next", "observation"][:-1][cont])


def test_gym_wrapper_and_uniform():
    import gymnasium as gym

    env = TransformedEnv(
        GymWrapper(gym.make("CartPole-v1")), NoisyVelocity(0.01, "uniform", seed=0)
    )
    check_env_specs(env)
    noise = env.rollout(20, break_when_any_done=False)["next", "transition_noise"]
    assert noise.abs().max() <= 0.01 * 3**0.5 + 1e-7


@pytest.mark.parametrize("env_id", ENVS)
def test_collector(env_id):
    env = make_env(env_id, std=0.01)
    collector = Collector(env, None, frames_per_batch=100, total_frames=300)
    frames = 0
    for batch in collector:
        assert batch["next", "transition_noise"].shape == (100, len(env.transform.velocity_indices))
        diff = batch["next", "observation"] - batch["next", "nominal_observation"]
        assert diff.abs().sum() > 0
        frames += batch.numel()
    collector.shutdown()
    assert frames == 300


def _cartpole_worker(seed):
    return make_env("CartPole-v1", std=0.05, seed=seed)


def test_serial_env_workers_have_independent_noise():
    from functools import partial

    env = SerialEnv(2, [partial(_cartpole_worker, 0), partial(_cartpole_worker, 1)])
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=False)
    noise = td["next", "transition_noise"]
    assert noise.shape == (2, 10, 2)
    assert not torch.equal(noise[0], noise[1])
    diff = td["next", "observation"] - td["next", "nominal_observation"]
    torch.testing.assert_close(diff[..., [1, 3]], noise, atol=1e-6, rtol=0)
    env.close()


def test_unknown_env_errors_and_generic_mujoco():
    with pytest.raises(ValueError, match="'Pendulum-v1'.*register_simulator"):
        TransformedEnv(GymEnv("Pendulum-v1"), NoisyVelocity(0.01)).reset()
    if HAS_MUJOCO:
        with pytest.raises(ValueError, match="'Swimmer-v5'"):
            TransformedEnv(GymEnv("Swimmer-v5"), NoisyVelocity(0.01)).reset()
        env = TransformedEnv(GymEnv("Swimmer-v5"), NoisyVelocity(0.01, velocity_indices=[3, 4]))
        check_env_specs(env)
        assert env.rollout(3)["next", "transition_noise"].shape == (3, 2)


@pytest.mark.slow  # spawns two processes: ~17 s on one shared core
def test_parallel_env():
    from functools import partial

    start = time.perf_counter()
    env = ParallelEnv(2, [partial(_cartpole_worker, 0), partial(_cartpole_worker, 1)])
    td = env.rollout(5, break_when_any_done=False)
    env.close()
    noise = td["next", "transition_noise"]
    assert noise.shape == (2, 5, 2)
    diff = td["next", "observation"] - td["next", "nominal_observation"]
    torch.testing.assert_close(diff[..., [1, 3]], noise, atol=1e-6, rtol=0)
    assert time.perf_counter() - start < 60


def _unseeded_cartpole():
    return TransformedEnv(GymEnv("CartPole-v1"), NoisyVelocity(0.05))


def test_set_seed_reaches_noise_in_gym_and_serial_envs():
    env = _unseeded_cartpole()
    env.set_seed(3)
    torch.manual_seed(0)  # the random actions
    a = env.rollout(20, break_when_any_done=False)
    env.set_seed(3)
    torch.manual_seed(0)
    b = env.rollout(20, break_when_any_done=False)
    assert torch.equal(a["next", "transition_noise"], b["next", "transition_noise"])
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    serial = SerialEnv(2, [_unseeded_cartpole] * 2)
    serial.set_seed(3)
    torch.manual_seed(0)
    noise = serial.rollout(50, break_when_any_done=False)["next", "transition_noise"]
    serial.set_seed(3)
    torch.manual_seed(0)
    again = serial.rollout(50, break_when_any_done=False)["next", "transition_noise"]
    serial.close()
    assert torch.equal(noise, again)
    live = (noise != 0).all(-1).all(0)  # steps where neither worker was done
    corr = torch.corrcoef(noise[:, live].reshape(2, -1).double())[0, 1]
    assert corr.abs() < 0.3


def test_noisy_velocity_above_parallel_env_is_refused():
    env = ParallelEnv(2, [_unseeded_cartpole] * 2)  # workers start lazily: nothing is spawned
    with pytest.raises(ValueError, match="ParallelEnv.*inside each worker"):
        TransformedEnv(env, NoisyVelocity(0.05))


@pytest.mark.slow  # spawns two processes
def test_parallel_env_set_seed_seeds_each_worker():
    runs = []
    for _ in range(2):
        env = ParallelEnv(2, [_unseeded_cartpole] * 2)
        env.set_seed(0)
        torch.manual_seed(0)
        runs.append(env.rollout(30, break_when_any_done=False)["next", "transition_noise"])
        env.close()
    assert torch.equal(runs[0], runs[1])
    assert not torch.equal(runs[0][0], runs[0][1])
