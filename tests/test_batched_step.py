"""BatchedMujocoStep against gymnasium's own ``env.step``, bit for bit, and when it must decline.

Every env it serves is tested: v4 and v5 of Hopper, Walker2d, HalfCheetah, Ant, InvertedPendulum
and Reacher.

The oracle is a second set of envs, made and seeded the same way, stepped one ``env.step`` at a
time with the per-env :func:`perturb_velocity`. Actions are large enough that Hopper and Walker2d
fall (``terminated``) and the time limit is short (``truncated``), so resets land mid-batch.
"""

from __future__ import annotations

import functools
import importlib.util

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium") is None or importlib.util.find_spec("mujoco") is None,
    reason="needs gymnasium and mujoco",
)

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv  # noqa: E402

from torchrl_tg.collectors import VectorCollector  # noqa: E402
from torchrl_tg.envs import find_simulator  # noqa: E402
from torchrl_tg.envs.batched_step import BatchedMujocoStep, _row_sums  # noqa: E402
from torchrl_tg.envs.noise import perturb_velocity, velocity_index  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402
from torchrl_tg.training.factories import make_env, make_models  # noqa: E402

ENVS = [f"{name}-{version}" for version in ("v4", "v5") for name in
        ("Hopper", "Walker2d", "HalfCheetah", "Ant", "InvertedPendulum", "Reacher")]
NEVER_TERMINATE = ("HalfCheetah", "Reacher")


def _make(env_id, n, limit=23, **kw):
    envs = [gym.make(env_id, max_episode_steps=limit, **kw) for _ in range(n)]
    for i, e in enumerate(envs):
        e.reset(seed=10 + i)
    return envs


def _physics(env):
    u = env.unwrapped
    size = mujoco.mj_stateSize(u.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.empty(size)
    mujoco.mj_getState(u.model, u.data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return state


@pytest.mark.parametrize("share_models", [False, True], ids=["own_models", "shared_models"])
@pytest.mark.parametrize("env_id", ENVS)
def test_steps_and_perturbations_match_env_step_bitwise(env_id, share_models):
    n = 3
    limit = 4 if env_id.startswith("InvertedPendulum") else 23  # it falls within ~10 steps
    fast, ref = _make(env_id, n, limit), _make(env_id, n, limit)
    nu = fast[0].action_space.shape[0]
    obs_dim = fast[0].observation_space.shape[0]
    rng = np.random.default_rng(0)
    for e in fast + ref:  # the passive checker's first step goes through the wrappers
        e.step(np.zeros(nu, np.float32))
    stepper = BatchedMujocoStep.for_envs(fast, share_models=share_models)
    assert stepper is not None and stepper.ready()
    assert stepper.num_models == (1 if share_models else n)
    adapter, indices = find_simulator(ref[0])
    idx = velocity_index(adapter, indices)
    adapters = [find_simulator(e)[0] for e in ref]
    obs = np.empty((n, obs_dim), np.float32)
    dones = {"terminated": 0, "truncated": 0}
    for _ in range(120):
        actions = rng.uniform(-3, 3, (n, nu)).astype(np.float32)
        reward, terminated, truncated = stepper.step(actions, obs)
        for i, e in enumerate(ref):
            o, r, te, tr, _ = e.step(actions[i])
            assert np.array_equal(obs[i], o.astype(np.float32))
            assert reward[i] == r and type(r)(reward[i]) == r  # float64, same bits
            assert (bool(terminated[i]), bool(truncated[i])) == (te, tr)
        live = np.flatnonzero(~(terminated | truncated))
        noise = rng.normal(0, 0.3, (len(live), len(indices))).astype(np.float32)
        stepper.perturb(live, idx, noise, obs)
        for j, i in enumerate(live):
            assert np.array_equal(obs[i], perturb_velocity(adapters[i], idx, noise[j]).astype(np.float32))
        for i in np.flatnonzero(terminated | truncated):
            assert np.array_equal(fast[i].reset()[0], ref[i].reset()[0])
        dones["terminated"] += int(terminated.sum())
        dones["truncated"] += int(truncated.sum())
        for a, b in zip(fast, ref):
            assert np.array_equal(_physics(a), _physics(b))
            assert np.array_equal(a.unwrapped.data.cfrc_ext, b.unwrapped.data.cfrc_ext)  # rnePostConstraint's
            assert a._elapsed_steps == b._elapsed_steps  # TimeLimit's counter, as the wrapper keeps it
    assert dones["truncated"] > 0
    if not env_id.startswith(NEVER_TERMINATE):
        assert dones["terminated"] > 0


@pytest.mark.parametrize("env_id", ["Hopper-v4", "HalfCheetah-v5", "Ant-v5", "Reacher-v4"])
def test_a_subset_of_rows_steps_those_envs_as_env_step_and_leaves_the_others(env_id):
    """``step(..., rows=)``: the envs ``rows`` step as ``env.step`` (their entries of the outputs
    bitwise the oracle's), the others keep their physics state and time-limit counter exactly."""
    n = 4
    fast, ref = _make(env_id, n), _make(env_id, n)
    nu = fast[0].action_space.shape[0]
    for e in fast + ref:
        e.step(np.zeros(nu, np.float32))
    stepper = BatchedMujocoStep.for_envs(fast)
    obs = np.zeros((n, fast[0].observation_space.shape[0]), np.float32)
    rng = np.random.default_rng(1)
    subsets = [np.array([0, 2]), np.array([1, 2, 3]), np.array([3]), np.arange(n)]
    for k in range(40):
        rows = subsets[k % len(subsets)]
        before = [(_physics(e), e._elapsed_steps) for e in fast]
        actions = rng.uniform(-1, 1, (n, nu)).astype(np.float32)
        reward, terminated, truncated = stepper.step(actions, obs, rows)
        for i in range(n):
            if i in rows:
                o, r, te, tr, _ = ref[i].step(actions[i])
                assert np.array_equal(obs[i], o.astype(np.float32))
                assert reward[i] == r and (bool(terminated[i]), bool(truncated[i])) == (te, tr)
                assert np.array_equal(_physics(fast[i]), _physics(ref[i]))
                if te or tr:
                    assert np.array_equal(fast[i].reset()[0], ref[i].reset()[0])
            else:
                assert np.array_equal(_physics(fast[i]), before[i][0]) and fast[i]._elapsed_steps == before[i][1]


def test_shared_models_keep_a_changed_model_its_own():
    """``share_models=True`` shares only equal models: an env whose model differs (a mass 1.3x, as a
    parameter shift writes it; or a friction changed by one ulp) steps with its own, as ``env.step``
    does, and the others share the first env's."""
    n = 4
    fast, ref = _make("HalfCheetah-v4", n), _make("HalfCheetah-v4", n)
    for envs in (fast, ref):
        envs[1].unwrapped.model.body_mass[:] *= 1.3
        envs[3].unwrapped.model.geom_friction[0, 0] = np.nextafter(envs[3].unwrapped.model.geom_friction[0, 0], 2.0)
        for e in envs:
            e.step(np.zeros(6, np.float32))
    stepper = BatchedMujocoStep.for_envs(fast, share_models=True)
    assert stepper.num_models == 3
    obs = np.empty((n, 17), np.float32)
    rng = np.random.default_rng(2)
    for _ in range(30):
        actions = rng.uniform(-1, 1, (n, 6)).astype(np.float32)
        reward, _, _ = stepper.step(actions, obs)
        for i, e in enumerate(ref):
            o, r, _, _, _ = e.step(actions[i])
            assert np.array_equal(obs[i], o.astype(np.float32)) and reward[i] == r
    for a, b in zip(fast, ref):
        assert np.array_equal(_physics(a), _physics(b))


def test_not_ready_before_the_first_checked_step():
    envs = _make("Hopper-v5", 2)
    stepper = BatchedMujocoStep.for_envs(envs)
    assert not stepper.ready()
    for e in envs:
        e.step(np.zeros(3, np.float32))
    assert stepper.ready()


class _SubHopper(HopperEnv):
    """A subclass may override ``step``: the batched step must not stand in for it."""


@pytest.mark.parametrize("case", ["extra_wrapper", "two_time_limits", "subclass", "mixed_settings",
                                  "mixed_classes", "mixed_versions", "cartpole", "humanoid"])
def test_declines_what_it_does_not_reproduce(case):
    if case == "extra_wrapper":
        envs = [gym.wrappers.ClipAction(gym.make("Hopper-v5"))]
    elif case == "two_time_limits":
        envs = [gym.wrappers.TimeLimit(gym.make("Hopper-v5"), 50)]
    elif case == "subclass":
        envs = [gym.wrappers.TimeLimit(_SubHopper(), 1000)]
    elif case == "mixed_settings":
        envs = [gym.make("Hopper-v5"), gym.make("Hopper-v5", forward_reward_weight=2.0)]
    elif case == "mixed_classes":
        envs = [gym.make("Hopper-v5"), gym.make("Walker2d-v5")]
    elif case == "mixed_versions":
        envs = [gym.make("Hopper-v4"), gym.make("Hopper-v5")]
    elif case == "cartpole":
        envs = [gym.make("CartPole-v1")]
    else:
        envs = [gym.make("Humanoid-v5")]  # not a supported class
    assert BatchedMujocoStep.for_envs(envs) is None


_LOCOMOTION = {"forward_reward_weight": 2.5, "ctrl_cost_weight": 0.3, "healthy_reward": 0.7,
               "terminate_when_unhealthy": False, "exclude_current_positions_from_observation": False}
_ANT = {"ctrl_cost_weight": 0.3, "contact_cost_weight": 2e-3, "healthy_reward": 0.7,
        "terminate_when_unhealthy": False, "healthy_z_range": (0.3, 0.9),
        "contact_force_range": (-0.5, 0.7), "exclude_current_positions_from_observation": False}


@pytest.mark.parametrize(("env_id", "kw"), [
    ("Hopper-v5", _LOCOMOTION), ("Hopper-v4", _LOCOMOTION),  # v4 pays healthy_reward when it falls
    ("Ant-v4", {**_ANT, "use_contact_forces": True}),  # contact forces observed and paid for
    ("Ant-v5", {**_ANT, "forward_reward_weight": 2.5, "include_cfrc_ext_in_observation": False}),
    ("Reacher-v5", {"reward_dist_weight": 0.3, "reward_control_weight": 2.5}),
])
def test_settings_other_than_the_defaults_are_read_from_the_env(env_id, kw):
    fast, ref = _make(env_id, 2, **kw), _make(env_id, 2, **kw)
    nu = fast[0].action_space.shape[0]
    for e in fast + ref:
        e.step(np.zeros(nu, np.float32))
    stepper = BatchedMujocoStep.for_envs(fast)
    assert stepper is not None
    obs = np.empty((2, fast[0].observation_space.shape[0]), np.float32)
    rng = np.random.default_rng(1)
    for _ in range(40):
        actions = rng.uniform(-3, 3, (2, nu)).astype(np.float32)
        reward, terminated, truncated = stepper.step(actions, obs)
        assert not terminated.any()
        for i, e in enumerate(ref):
            o, r, te, _, _ = e.step(actions[i])
            assert np.array_equal(obs[i], o.astype(np.float32)) and reward[i] == r and not te
        for i in np.flatnonzero(truncated):
            assert np.array_equal(fast[i].reset()[0], ref[i].reset()[0])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_row_sums_are_numpys_1d_sums(dtype):
    """The control and contact costs' sums over rows: numpy's pairwise order, for every length."""
    rng = np.random.default_rng(2)
    for m in range(1, 129):
        x = np.square(rng.standard_normal((50, m))).astype(dtype)
        got = _row_sums(x)
        assert got.dtype == dtype
        assert np.array_equal(got, np.array([np.sum(row) for row in x], dtype)), m


@pytest.mark.parametrize("env", ["hopper", "halfcheetah", "ant", "reacher_v4"])
def test_vector_collector_batches_and_resume_match_the_env_step_loop(env):
    """The collector's batches are the same with and without the batched step, across a resume."""
    cfg = compose_config([f"env={env}"])
    torch.manual_seed(0)
    proof = make_env(cfg.env, seed=0)
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof)
    proof.close()

    def collector(batched):
        return VectorCollector([functools.partial(gym.make, cfg.env.id, max_episode_steps=40)] * 2,
                               models.actor, frames_per_batch=128, noise_std=0.3, seed=5,
                               batched_step=batched)

    def batches(col, k):
        torch.manual_seed(7)
        return [col.rollout() for _ in range(k)]

    fast, loop = collector(True), collector(False)
    a, b = batches(fast, 2), batches(loop, 2)
    assert isinstance(fast._stepper, BatchedMujocoStep) and loop._stepper is None
    # resume the fast collector's state in a loop collector and the other way round
    fast2, loop2 = collector(False), collector(True)
    fast2.load_state_dict(fast.state_dict())
    loop2.load_state_dict(loop.state_dict())
    a += batches(fast2, 1)
    b += batches(loop2, 1)
    assert sum(int(x["next", "done"].sum()) for x in a) > 0
    for x, y in zip(a, b):
        for k in x.keys(True, True):
            assert torch.equal(x[k], y[k]), k
