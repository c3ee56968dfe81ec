"""VectorCollector against TorchRL's Collector: same batches bit for bit, plus its own invariants.

The oracle is the TorchRL pipeline of ``make_collector(backend=single)`` (``GymEnv`` +
``NoisyVelocity`` + ``DoubleToFloat`` + ``ClipTransform`` + ``StepCounter`` + ``RewardSum``, the
``ProbabilisticActor`` called on a TensorDict). With the same seeds, the VectorCollector must yield
the same keys, dtypes and values, including the velocity noise and the policy's random draws.
"""

from __future__ import annotations

import functools
import importlib.util
import io

import pytest
import torch

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium") is None or importlib.util.find_spec("mujoco") is None,
    reason="needs gymnasium and mujoco",
)

import gymnasium as gym  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.envs import ExplorationType  # noqa: E402

from torchrl_tg.collectors import LeanPolicy, VectorCollector, torchrl_seed_chain  # noqa: E402
from torchrl_tg.training.config import compose_config, validate_config  # noqa: E402
from torchrl_tg.training.factories import make_collector, make_env, make_models  # noqa: E402

SEED = 3


def compose_cfg(overrides):
    return compose_config(list(overrides))


def _setup(env, num_envs=1, frames=128, extra=()):
    cfg = compose_cfg([f"env={env}", f"collector.num_envs={num_envs}",
                       f"collector.frames_per_batch={frames}", *extra])
    torch.manual_seed(0)
    proof = make_env(cfg.env, seed=0)
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof)
    obs_dim = proof.observation_spec["observation"].shape[-1]
    proof.close()
    # non-trivial normaliser statistics, so normalisation and clipping are exercised
    models.normalizer.update(torch.randn(256, obs_dim) * 3 + 1)
    return cfg, models


def _vector(cfg, models, *, seed=SEED, total_frames=-1, **kw):
    noise = cfg.env.noise
    kw.setdefault("noise_std", noise.std)
    kw.setdefault("noise_distribution", noise.distribution)
    if kw["noise_distribution"] == "kl_ball":
        kw.setdefault("kl_radius", noise.kl_radius)
        kw.setdefault("num_sigma_points", noise.num_sigma_points)
    return VectorCollector(
        [functools.partial(gym.make, cfg.env.id)] * cfg.collector.num_envs, models.actor,
        frames_per_batch=cfg.collector.frames_per_batch, total_frames=total_frames, seed=seed, **kw,
    )


def _batches(collector, n, rng_seed=1):
    torch.manual_seed(rng_seed)
    it = iter(collector)
    return [next(it) for _ in range(n)]


def _assert_same(a: TensorDictBase, b: TensorDictBase):
    ka, kb = set(a.keys(True, True)), set(b.keys(True, True))
    assert ka == kb, (ka ^ kb)
    assert a.batch_size == b.batch_size
    for k in ka:
        x, y = a[k], b[k]
        assert x.dtype == y.dtype and x.shape == y.shape, (k, x.dtype, y.dtype, x.shape, y.shape)
        assert torch.equal(x, y), (k, (x.float() - y.float()).abs().max())


@pytest.mark.parametrize(
    "env,num_envs,distribution",
    [("hopper", 1, "gaussian"), ("cartpole", 1, "gaussian"), ("cartpole", 1, "uniform"),
     ("hopper", 4, "gaussian"), ("cartpole", 1, "kl_ball"), ("hopper", 4, "kl_ball")],
)
def test_matches_torchrl_collector_stochastic(env, num_envs, distribution):
    """Noise on, stochastic policy: identical keys, dtypes, values and draws over two batches."""
    cfg, models = _setup(env, num_envs, extra=[f"env.noise.distribution={distribution}"])
    reference = _batches(make_collector(cfg.collector, cfg.env, models.actor, seed=SEED, total_frames=256), 2)
    ours = _batches(_vector(cfg, models, total_frames=256), 2)
    assert len(ours) == 2
    for a, b in zip(reference, ours):
        _assert_same(a, b)
    dones = sum(int(b["next", "done"].sum()) for b in ours)
    assert dones >= 2  # episode boundaries (same-step reset) are covered


@pytest.mark.parametrize("env", ["hopper", "cartpole"])
def test_matches_torchrl_collector_deterministic_no_noise(env):
    """``distribution=none`` and a deterministic policy (exercises ``_dist_sample``)."""
    cfg, models = _setup(env, 1, extra=["env.noise.distribution=none"])
    ref_env = make_env(cfg.env, seed=SEED)
    reference = Collector(ref_env, models.actor, frames_per_batch=128, total_frames=128,
                          exploration_type=ExplorationType.DETERMINISTIC,
                          auto_register_policy_transforms=False)
    (a,) = _batches(reference, 1)
    (b,) = _batches(_vector(cfg, models, exploration_type="deterministic"), 1)
    _assert_same(a, b)
    assert not b["next", "transition_noise"].any()
    assert torch.equal(b["next", "observation"], b["next", "nominal_observation"])


def test_seed_chain_matches_torchrl():
    from torchrl.envs import SerialEnv

    envs = SerialEnv(3, [lambda: make_env(compose_cfg(["env=cartpole"]).env)] * 3)
    assert envs.set_seed(5) == torchrl_seed_chain(5, 4)[-1]
    envs.close()


def test_batched_shapes_and_episode_bookkeeping():
    cfg, models = _setup("hopper", 4, frames=400)
    col = _vector(cfg, models)
    b1, b2 = _batches(col, 2)
    n, T = 4, 100
    assert b1.batch_size == (n, T)
    obs_dim = b1["observation"].shape[-1]
    shapes = {
        "observation": (n, T, obs_dim), "action": (n, T, 3), "action_log_prob": (n, T),
        "loc": (n, T, 3), "scale": (n, T, 3), "observation_normalized": (n, T, obs_dim),
        "step_count": (n, T, 1), "episode_reward": (n, T, 1), "transition_noise": (n, T, 6),
        ("next", "reward"): (n, T, 1), ("next", "done"): (n, T, 1), ("collector", "traj_ids"): (n, T),
    }
    for k, s in shapes.items():
        assert tuple(b1[k].shape) == s, k
    assert b1["step_count"].dtype == torch.int64 and b1["next", "done"].dtype == torch.bool
    for b in (b1, b2):
        nxt = b["next"]
        done = nxt["done"].squeeze(-1)
        assert torch.equal(nxt["done"], nxt["terminated"] | nxt["truncated"])
        assert not b["done"].any()
        assert torch.equal(nxt["step_count"], b["step_count"] + 1)
        assert torch.equal(nxt["episode_reward"], b["episode_reward"] + nxt["reward"])
        # within a batch: the root of t + 1 is the next of t, or a fresh episode after a done
        keep = ~done[:, :-1]
        for key in ("observation", "nominal_observation", "transition_noise", "step_count", "episode_reward"):
            assert torch.equal(b[key][:, 1:][keep], nxt[key][:, :-1][keep]), key
        reset = done[:, :-1]
        assert (b["step_count"][:, 1:][reset] == 0).all()
        assert (b["episode_reward"][:, 1:][reset] == 0).all()
        assert (b["transition_noise"][:, 1:][reset] == 0).all()
        assert torch.equal(b["observation"][:, 1:][reset], b["nominal_observation"][:, 1:][reset])
        traj = b["collector", "traj_ids"]
        assert torch.equal(traj[:, 1:] != traj[:, :-1], done[:, :-1])
    # across batches: the carried state continues
    last_done = b1["next", "done"][:, -1, 0]
    assert torch.equal(b2["observation"][:, 0][~last_done], b1["next", "observation"][:, -1][~last_done])
    assert torch.equal(b2["step_count"][:, 0][~last_done], b1["next", "step_count"][:, -1][~last_done])
    col.shutdown()


@pytest.mark.parametrize("env", ["hopper", "cartpole"])
def test_noise_is_what_changed_the_velocities(env):
    from torchrl_tg.envs.simulators import find_simulator, velocity_observation_indices

    cfg, models = _setup(env, 2, frames=200, extra=["env.noise.std=0.05"])
    col = _vector(cfg, models)
    (b,) = _batches(col, 1)
    adapter, idx = find_simulator(gym.make(cfg.env.id))
    obs_idx = list(velocity_observation_indices(adapter, idx))
    nxt = b["next"]
    diff = nxt["observation"] - nxt["nominal_observation"]
    noise = nxt["transition_noise"]
    done = nxt["done"].squeeze(-1)
    live = ~done
    assert (noise[done] == 0).all() and (diff[done] == 0).all()
    assert (noise[live].abs() > 0).all()
    # observation - nominal_observation == noise on the velocity entries (up to float32 casts,
    # and the env's own velocity clip for Hopper), zero elsewhere
    assert torch.allclose(diff[live][:, obs_idx], noise[live], atol=1e-5)
    others = [i for i in range(diff.shape[-1]) if i not in obs_idx]
    if others:
        assert (diff[..., others] == 0).all()
    col.shutdown()


def test_noise_source_is_called_once_per_step_on_the_batch():
    cfg, models = _setup("hopper", 3, frames=60)
    calls = []

    def source(td):
        calls.append(td)
        return torch.full((td.shape[0], 6), 0.02) * td["action"][:, :1].sign()

    col = _vector(cfg, models, noise_source=source, noise_distribution="none")
    (b,) = _batches(col, 1)
    assert len(calls) == 20
    assert all(td.batch_size == (3,) and {"observation", "action"} <= set(td.keys()) for td in calls)
    nxt = b["next"]
    live = ~nxt["done"].squeeze(-1)
    expected = (torch.full((3, 20, 6), 0.02) * b["action"][..., :1].sign())[live]
    assert torch.equal(nxt["transition_noise"][live], expected)
    bad = _vector(cfg, models, noise_source=lambda td: torch.zeros(6))
    with pytest.raises(ValueError, match="noise_source must return"):
        next(iter(bad))
    # the source is changed with set_noise_source, never by assignment
    with pytest.raises(AttributeError, match=r"set_noise_source\(fn\)"):
        col.noise_source = None
    assert col.noise_source is source
    with pytest.raises(ValueError, match="noise_source must be callable"):
        col.set_noise_source(3)
    col.set_noise_source(None)
    assert col.noise_source is None


def test_adversary_noise_source():
    """The transition adversary's sampler plugs in as a noise source (adversarial collection)."""
    cfg, models = _setup("hopper", 2, frames=40, extra=["algo=tg_ppo"])
    assert models.adversary is not None
    col = _vector(cfg, models, noise_source=models.adversary.noise_source())
    (b,) = _batches(col, 1)
    assert b["next", "transition_noise"].abs().sum() > 0


@pytest.mark.parametrize("env,num_envs,distribution",
                         [("hopper", 2, "gaussian"), ("cartpole", 1, "gaussian"), ("hopper", 2, "kl_ball")])
def test_resume_via_state_dict_is_exact(env, num_envs, distribution):
    """kl_ball: the state holds each env's current kernel (a fresh collector's reset drew others)."""
    cfg, models = _setup(env, num_envs, frames=100, extra=[f"env.noise.distribution={distribution}"])
    col = _vector(cfg, models)
    (first,) = _batches(col, 1)
    buf = io.BytesIO()
    torch.save({"collector": col.state_dict(), "rng": torch.get_rng_state()}, buf)
    expected = next(iter(col))
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    fresh = _vector(cfg, models, seed=123)  # a different seed: everything must come from the state
    if distribution == "kl_ball":
        fresh.reset()
        assert not torch.equal(torch.from_numpy(fresh._kernel_logits), state["collector"]["kernel_logits"])
    fresh.load_state_dict(state["collector"])
    torch.set_rng_state(state["rng"])
    _assert_same(expected, next(iter(fresh)))
    with pytest.raises(Exception, match="envs"):
        _vector(compose_cfg([f"env={env}", "collector.num_envs=3", "collector.frames_per_batch=99"]),
                models).load_state_dict(state["collector"])


def test_config_and_factory():
    for name in ("vector", "vector8"):
        cfg = compose_cfg([f"collector={name}"])
        validate_config(cfg)
        assert cfg.collector.backend == "vector"
    cfg = compose_cfg(["collector=vector8", "algo=tg_ppo", "adversary.collection=adversarial"])
    validate_config(cfg)
    cfg, models = _setup("cartpole", 2, frames=64, extra=["collector.backend=vector"])
    col = make_collector(cfg.collector, cfg.env, models.actor, seed=0, total_frames=128)
    assert isinstance(col, VectorCollector)
    assert [b.batch_size for b in col] == [torch.Size([2, 32])] * 2
    col.update_policy_weights_()
    col.shutdown()


def test_lean_policy_falls_back_for_unknown_modules():
    """An actor LeanPolicy cannot read is called on a TensorDict instead (same data)."""
    from tensordict.nn import TensorDictModuleBase, TensorDictSequential
    from torchrl.modules import ProbabilisticActor

    class Doubler(TensorDictModuleBase):
        in_keys, out_keys = ["observation"], ["doubled"]

        def forward(self, td):
            td["doubled"] = td["observation"] * 2
            return td

    net = TensorDictModule(torch.nn.Linear(4, 2), ["doubled"], ["logits"])
    actor = ProbabilisticActor(TensorDictSequential(Doubler(), net), in_keys=["logits"],
                               return_log_prob=True, distribution_class=torch.distributions.Categorical)
    assert LeanPolicy.from_actor(actor) is None
    col = VectorCollector([lambda: gym.make("CartPole-v1")], actor, frames_per_batch=16, seed=0)
    b = next(iter(col))
    assert {"doubled", "logits", "action", "action_log_prob"} <= set(b.keys())
    assert b["action"].dtype == torch.int64 and b.batch_size == (16,)


def test_train_resume_with_vector_backend(tmp_path):
    """Training with collector=vector: a run split in two equals one uninterrupted run."""
    from torchrl_tg.training import job as train

    base = ["env=hopper", "algo=ppo", "collector=vector8", "algo.num_epochs=1", "algo.num_minibatches=2",
            "eval.episodes=1", "eval.max_steps=10", "eval.interval=1000", "logger=none",
            "logger.progress_bar=false", "collector.frames_per_batch=64", "collector.total_frames=192",
            "checkpoint_interval=64"]
    full = train.run(compose_cfg(base), tmp_path / "full")
    train.run(compose_cfg([*base, "stop_after_frames=64"]), tmp_path / "part1")
    part2 = train.run(compose_cfg([*base, f"resume={tmp_path / 'part1'}"]), tmp_path / "part2")
    assert full["frames"] == part2["frames"] == 192
    a = torch.load(tmp_path / "full" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "part2" / "checkpoints" / "last.pt", weights_only=True)
    assert "collector_state" in a
    for group in a["models"]:
        for k, v in a["models"][group].items():
            assert torch.equal(v, b["models"][group][k]), (group, k)


def test_weights_from_refreshes_the_collecting_copy():
    """With a separate trainer copy (device != cpu in train.py), update_policy_weights_ syncs it."""
    import copy

    cfg, models = _setup("hopper", 1, frames=16)
    trainer_actor = models.actor
    collecting = copy.deepcopy(trainer_actor)
    col = VectorCollector([lambda: gym.make("Hopper-v5")], collecting, frames_per_batch=16,
                          total_frames=48, noise_std=0.01, seed=0, weights_from=trainer_actor,
                          exploration_type="deterministic")
    batches = iter(col)
    with torch.no_grad():
        for p in trainer_actor.parameters():
            p.add_(0.5)

    def trainer_loc(batch):
        with torch.no_grad():
            return trainer_actor(batch.select("observation").clone())["loc"]

    stale = next(batches)
    assert not torch.allclose(stale["loc"], trainer_loc(stale))
    col.update_policy_weights_()
    fresh = next(batches)
    torch.testing.assert_close(fresh["loc"], trainer_loc(fresh))
    col.shutdown()
