"""NoisyVelocity on a mock simulator with known linear dynamics (no gym needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import ObservationNorm
from torchrl.envs.utils import check_env_specs

from torchrl_tg.envs import (
    NoisyVelocity,
    SimulatorAdapter,
    register_simulator,
    unregister_simulator,
)

N = 3  # velocity dims of the mock
DT = 0.1


class _LinearAdapter(SimulatorAdapter):
    velocity_size = N

    def __init__(self, env: LinearEnv) -> None:
        self.env = env
        self.velocity_observation_indices = tuple(N + i for i in range(N))

    def get_velocity(self) -> np.ndarray:
        return self.env.vel

    def set_velocity(self, velocity: np.ndarray) -> None:
        self.env.vel = np.array(velocity, dtype=np.float64)

    def observe(self) -> np.ndarray:
        return self.env.observe()


class LinearEnv(EnvBase):
    """pos' = pos + DT vel, vel' = vel + DT action; obs = [pos, vel]; truncates after max_steps."""

    def __init__(self, batch_size=(), max_steps: int = 1000):
        super().__init__(batch_size=torch.Size(batch_size))
        b = tuple(self.batch_size)
        self.max_steps = max_steps
        self.observation_spec = Composite(
            observation=Unbounded((*b, 2 * N), dtype=torch.float64),
            extra=Composite(untouched=Unbounded((*b, 1), dtype=torch.float64), shape=b),
            shape=b,
        )
        self.action_spec = Unbounded((*b, N), dtype=torch.float64)
        self.reward_spec = Unbounded((*b, 1), dtype=torch.float64)
        self.full_done_spec = Composite(
            done=Categorical(2, (*b, 1), dtype=torch.bool),
            terminated=Categorical(2, (*b, 1), dtype=torch.bool),
            truncated=Categorical(2, (*b, 1), dtype=torch.bool),
            shape=b,
        )
        self.pos = np.zeros((*b, N))
        self.vel = np.zeros((*b, N))
        self.count = np.zeros(b, dtype=np.int64)
        self._rng = np.random.default_rng(0)

    def observe(self) -> np.ndarray:
        return np.concatenate([self.pos, self.vel], -1)

    def _untouched(self) -> torch.Tensor:
        return torch.as_tensor(self.count[..., None] * 1.0 + 0.5)

    def _set_seed(self, seed):
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict=None, **kwargs):
        b = tuple(self.batch_size)
        mask = np.ones(b, dtype=bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(b).numpy()
        self.pos[mask] = self._rng.normal(size=(*b, N))[mask]
        self.vel[mask] = self._rng.normal(size=(*b, N))[mask]
        self.count[mask] = 0
        return TensorDict(
            {
                "observation": torch.as_tensor(self.observe()),
                ("extra", "untouched"): self._untouched(),
                "done": torch.zeros((*b, 1), dtype=torch.bool),
                "terminated": torch.zeros((*b, 1), dtype=torch.bool),
                "truncated": torch.zeros((*b, 1), dtype=torch.bool),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict):
        b = tuple(self.batch_size)
        action = tensordict["action"].numpy()
        self.pos = self.pos + DT * self.vel
        self.vel = self.vel + DT * action
        self.count += 1
        truncated = torch.as_tensor(self.count >= self.max_steps).reshape(*b, 1)
        return TensorDict(
            {
                "observation": torch.as_tensor(self.observe()),
                ("extra", "untouched"): self._untouched(),
                "reward": torch.as_tensor(-(self.pos**2).sum(-1, keepdims=True)),
                "done": truncated.clone(),
                "terminated": torch.zeros((*b, 1), dtype=torch.bool),
                "truncated": truncated,
            },
            batch_size=self.batch_size,
        )


@pytest.fixture(autouse=True)
def _register_mock():
    register_simulator(LinearEnv, _LinearAdapter, overwrite=True)
    yield
    unregister_simulator(LinearEnv)


def make_env(batch_size=(), max_steps=1000, seed=0, **kw):
    base = LinearEnv(batch_size, max_steps=max_steps)
    base.set_seed(seed)
    kw.setdefault("std", 0.1)
    return TransformedEnv(base, NoisyVelocity(seed=seed, **kw))


BATCHES = [(), (2,), (2, 4)]


@pytest.mark.parametrize("batch_size", BATCHES)
@pytest.mark.parametrize("distribution", ["gaussian", "uniform", "none"])
def test_specs_and_shapes(batch_size, distribution):
    env = make_env(batch_size, distribution=distribution)
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "observation"].shape == (*batch_size, 5, 2 * N)
    assert td["next", "nominal_observation"].shape == (*batch_size, 5, 2 * N)
    assert td["next", "transition_noise"].shape == (*batch_size, 5, N)
    assert td["next", "transition_noise"].dtype == torch.float32
    reset = env.reset()
    assert (reset["transition_noise"] == 0).all()
    assert torch.equal(reset["nominal_observation"], reset["observation"])


def test_nested_keys_and_subset_of_indices():
    env = make_env(
        (2,),
        velocity_indices=[2, 0],
        nominal_observation_key=("tg", "nominal"),
        noise_key=("tg", "noise"),
    )
    check_env_specs(env)
    td = env.rollout(4)
    noise = td["next", "tg", "noise"]
    assert noise.shape == (2, 4, 2)
    diff = td["next", "observation"] - td["next", "tg", "nominal"]
    torch.testing.assert_close(diff[..., N + 2].float(), noise[..., 0])
    torch.testing.assert_close(diff[..., N + 0].float(), noise[..., 1])
    assert (diff[..., [0, 1, 2, N + 1]] == 0).all()


@pytest.mark.parametrize("batch_size", BATCHES)
def test_dynamics_oracle(batch_size):
    """Noise lands on the velocities, and the next step integrates the perturbed state."""
    env = make_env(batch_size, std=0.05)
    td = env.rollout(6)
    obs, nxt = td["observation"], td["next", "observation"]
    nominal, noise = td["next", "nominal_observation"], td["next", "transition_noise"]
    act = td["action"]
    pos, vel = obs[..., :N], obs[..., N:]
    # nominal step from the (perturbed) state the step started from
    torch.testing.assert_close(nominal[..., :N], pos + DT * vel)
    torch.testing.assert_close(nominal[..., N:], vel + DT * act)
    # perturbation: positions untouched, velocities shifted by exactly the emitted noise
    assert torch.equal(nxt[..., :N], nominal[..., :N])
    torch.testing.assert_close(nxt[..., N:] - nominal[..., N:], noise.double())
    assert (noise != 0).all()
    # the state carried to t+1 is the perturbed one
    torch.testing.assert_close(obs[..., 1:, :], nxt[..., :-1, :])


def test_dont_touch_key_and_reward_unchanged():
    torch.manual_seed(0)
    actions = torch.randn(8, 2, N, dtype=torch.float64)
    env = make_env((2,))
    base = LinearEnv((2,))
    base.set_seed(0)
    env.reset()
    base.reset()
    for a in actions:
        out = env.step(_with_action(env, a))
        ref = base.step(_with_action(base, a))
        assert torch.equal(out["next", "extra", "untouched"], ref["next", "extra", "untouched"])
    # rewards differ only through the perturbed state, the key itself is passed through
    assert "reward" in out["next"].keys()


def _with_action(env, action):
    return TensorDict({"action": action}, batch_size=env.batch_size)


def test_none_is_a_no_op():
    torch.manual_seed(0)
    env = make_env((2,), distribution="none")
    base = LinearEnv((2,))
    base.set_seed(0)
    td0, ref0 = env.reset(), base.reset()
    assert torch.equal(td0["observation"], ref0["observation"])
    for _ in range(5):
        a = torch.randn(2, N, dtype=torch.float64)
        out = env.step(_with_action(env, a))
        ref = base.step(_with_action(base, a))
        assert torch.equal(out["next", "observation"], ref["next", "observation"])
        assert torch.equal(out["next", "nominal_observation"], ref["next", "observation"])
        assert (out["next", "transition_noise"] == 0).all()
        assert torch.equal(out["next", "reward"], ref["next", "reward"])


def test_seeding_reproducible():
    def noise(env, steps=5):
        return env.rollout(steps)["next", "transition_noise"]

    a, b, c = make_env((2,), seed=1), make_env((2,), seed=1), make_env((2,), seed=2)
    torch.manual_seed(0)
    na = noise(a)
    torch.manual_seed(0)
    nb = noise(b)
    torch.manual_seed(0)
    nc = noise(c)
    assert torch.equal(na, nb)
    assert not torch.equal(na, nc)
    # set_seed restarts the stream; the global torch RNG does not affect it
    t = a.transform
    t.set_seed(1)
    first = t._draw(None, (4, N))
    torch.manual_seed(123)
    t.set_seed(1)
    assert torch.equal(first, t._draw(None, (4, N)))
    # the generator state travels in state_dict (checkpoint resume continues the stream)
    state = t.state_dict()
    after = t._draw(None, (4, N))
    t.set_seed(99)
    t.load_state_dict(state)
    assert torch.equal(after, t._draw(None, (4, N)))
    # clones get an independent copy of the stream
    clone = t.clone()
    assert torch.equal(t._draw(None, (3,)), clone._draw(None, (3,)))


@pytest.mark.parametrize("distribution", ["gaussian", "uniform"])
def test_noise_distribution(distribution):
    std = 0.01
    env = make_env((64,), std=std, distribution=distribution, seed=3)
    noise = env.rollout(200)["next", "transition_noise"].reshape(-1, N).double()
    n = noise.shape[0]
    # mean within 5 standard errors, std within 5 standard errors (4th-moment based)
    assert (noise.mean(0).abs() < 5 * std / math.sqrt(n)).all()
    kurt = 3.0 if distribution == "gaussian" else 1.8
    se_std = std * math.sqrt((kurt - 1) / (4 * n))
    assert ((noise.std(0) - std).abs() < 5 * se_std).all()
    half = math.sqrt(3) * std
    if distribution == "uniform":
        assert noise.abs().max() <= half + 1e-7
        assert noise.abs().max() > 0.99 * half
        torch.testing.assert_close(
            env.transform.uniform_half_width.item(), 0.01732, atol=1e-5, rtol=0
        )
    else:
        assert ((noise.abs() > half).double().mean() - 0.0833).abs() < 0.01  # P(|Z| > sqrt 3)


def test_noise_source_replaces_draw():
    seen = []

    def source(td):
        seen.append(td)
        return torch.full((*td.batch_size, N), 0.25) * td["action"].sign().float()

    env = make_env((2,), distribution="none", noise_source=source)
    td = env.rollout(3)
    assert len(seen) == 3
    assert {"observation", "action"} <= set(seen[0].keys())
    expected = 0.25 * td["action"].sign().float()
    torch.testing.assert_close(td["next", "transition_noise"], expected)
    diff = td["next", "observation"] - td["next", "nominal_observation"]
    torch.testing.assert_close(diff[..., N:].float(), expected)
    env.transform.set_noise_source(None)
    assert (env.rollout(3)["next", "transition_noise"] == 0).all()  # back to "none"

    env.transform.set_noise_source(lambda td: torch.zeros(N))
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        env.rollout(2)
    with pytest.raises(ValueError, match="callable"):
        env.transform.set_noise_source(3)
    module = torch.nn.Linear(1, 1)
    env.transform.set_noise_source(module)
    assert "noise_source" not in dict(env.transform.named_modules())


def test_no_noise_on_done_steps():
    env = make_env((3,), max_steps=4, std=0.1)
    td = env.rollout(10, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done.any() and (~done).any()
    noise = td["next", "transition_noise"]
    assert (noise[done] == 0).all()
    assert (noise[~done] != 0).all()
    assert torch.equal(td["next", "observation"][done], td["next", "nominal_observation"][done])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(std=-0.1), "std"),
        (dict(std=float("nan")), "std"),
        (dict(std=0.1, distribution="laplace"), "distribution"),
        (dict(std=0.1, velocity_indices=[]), "empty"),
        (dict(std=0.1, noise_source=3), "callable"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NoisyVelocity(**kwargs)


def test_bad_indices_and_unknown_env():
    # TorchRL builds specs lazily: the env-dependent checks fire on first spec access or reset
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        make_env(velocity_indices=[0, 3]).reset()
    with pytest.raises(ValueError, match="distinct"):
        _ = make_env(velocity_indices=[1, 1]).observation_spec
    unregister_simulator(LinearEnv)
    with pytest.raises(ValueError, match="LinearEnv.*register_simulator"):
        make_env().reset()


def test_adapter_method_instead_of_registry():
    class WithAdapter(LinearEnv):
        def simulator_adapter(self):
            adapter = _LinearAdapter(self)
            adapter.default_velocity_indices = (1,)
            return adapter

    unregister_simulator(LinearEnv)
    env = TransformedEnv(WithAdapter((2,)), NoisyVelocity(0.1, seed=0))
    check_env_specs(env)
    assert env.transform.velocity_indices == (1,)


def test_must_precede_observation_transforms():
    env = TransformedEnv(LinearEnv(), ObservationNorm(loc=0.0, scale=1.0, in_keys=["observation"]))
    env.append_transform(NoisyVelocity(0.1))
    with pytest.raises(ValueError, match="before ObservationNorm"):
        env.reset()


# ------------------------------------------------------------------ keys, seeding, misuse
def test_out_keys_are_declared():
    t = NoisyVelocity(0.1)
    assert t.out_keys == ["observation", "nominal_observation", "transition_noise"]
    assert t.in_keys == []
    custom = NoisyVelocity(
        0.1,
        observation_key=("agent", "obs"),
        nominal_observation_key=("agent", "nominal"),
        noise_key=("agent", "xi"),
    )
    assert custom.out_keys == [("agent", "obs"), ("agent", "nominal"), ("agent", "xi")]
    # every declared key is written, on reset and on step
    env = make_env((2,))
    td = env.rollout(2)
    for key in env.transform.out_keys:
        assert key in td.keys() and ("next", key) in td.keys(True)


def test_noise_source_cannot_be_assigned():
    env = make_env((2,))
    module = torch.nn.Linear(2 * N, N)
    for value in (lambda td: torch.zeros(2, N), module, None):
        with pytest.raises(AttributeError, match=r"set_noise_source\(fn\)"):
            env.transform.noise_source = value
    # nothing was registered or changed by the refused assignment
    assert env.transform.noise_source is None
    assert not list(env.transform.children())
    env.transform.set_noise_source(module)
    assert env.transform.noise_source is module


def _seedless_env(batch_size=(2,), **kw):
    return TransformedEnv(LinearEnv(batch_size), NoisyVelocity(0.1, **kw))


def _noise(env, steps=6):
    return env.rollout(steps, break_when_any_done=False)["next", "transition_noise"]


def test_env_set_seed_seeds_an_unseeded_transform():
    env = _seedless_env()
    assert env.transform.follows_env_seed
    env.set_seed(5)
    a = _noise(env)
    torch.manual_seed(123)  # the global RNG plays no part
    env.set_seed(5)
    b = _noise(env)
    env.set_seed(6)
    c = _noise(env)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    # env.set_seed(s) on an unseeded transform == NoisyVelocity(seed=s)
    assert torch.equal(a, _noise(make_env((2,), seed=5)))
    # the same through a Compose, and on a fresh env
    from torchrl.envs import Compose, StepCounter

    other = TransformedEnv(LinearEnv((2,)), Compose(NoisyVelocity(0.1), StepCounter()))
    other.set_seed(5)
    assert torch.equal(a, _noise(other))


def test_an_explicit_seed_is_not_overridden_by_env_set_seed():
    """The trainer's path (NoisyVelocity(seed=s) then env.set_seed(chain seed)) is unchanged."""
    env = _seedless_env(seed=1)
    assert not env.transform.follows_env_seed
    env.set_seed(7)
    got = _noise(env, steps=4)
    reference = torch.Generator().manual_seed(1)
    expected = torch.stack(
        [torch.randn((2, N), generator=reference, dtype=torch.float32) * torch.tensor(0.1)
         for _ in range(4)], dim=1,
    )
    assert torch.equal(got, expected)
    # set_seed(None) on the transform hands the stream back to the env's seeding
    env.transform.set_seed(None)
    env.set_seed(1)
    assert torch.equal(_noise(env, steps=4), expected)


def _worker():
    return TransformedEnv(LinearEnv(), NoisyVelocity(0.1))


def test_serial_env_set_seed_gives_reproducible_distinct_worker_streams():
    from torchrl.envs import SerialEnv

    env = SerialEnv(3, [_worker] * 3)
    env.set_seed(0)
    a = _noise(env, steps=200)
    env.set_seed(0)
    b = _noise(env, steps=200)
    env.close()
    assert a.shape == (3, 200, N)
    assert torch.equal(a, b)
    flat = a.reshape(3, -1).double()
    corr = torch.corrcoef(flat)
    off_diagonal = corr[~torch.eye(3, dtype=torch.bool)]
    # 600 draws per worker: independent streams give |corr| ~ 0.04; identical ones give 1
    assert off_diagonal.abs().max() < 0.2
    # a second batched env seeded the same way reproduces the streams
    again = SerialEnv(3, [_worker] * 3)
    again.set_seed(0)
    assert torch.equal(a, _noise(again, steps=200))
    again.close()


def test_noisy_velocity_above_a_batched_env_is_refused():
    from torchrl.envs import Compose, SerialEnv, StepCounter

    with pytest.raises(ValueError, match="inside each worker"):
        TransformedEnv(SerialEnv(2, [LinearEnv] * 2), NoisyVelocity(0.1))
    with pytest.raises(ValueError, match="inside each worker"):
        TransformedEnv(SerialEnv(2, [LinearEnv] * 2), Compose(StepCounter(), NoisyVelocity(0.1)))
    env = TransformedEnv(SerialEnv(2, [LinearEnv] * 2), StepCounter())
    with pytest.raises(ValueError, match="SerialEnv.*inside each worker"):
        env.append_transform(NoisyVelocity(0.1))


def test_float64_observation_with_a_float32_noise_source_names_double_to_float():
    net = torch.nn.Linear(2 * N, N)  # float32 weights; LinearEnv observes float64
    env = make_env((2,), distribution="none")
    env.transform.set_noise_source(lambda td: net(td["observation"]))
    with pytest.raises(ValueError, match="DoubleToFloat"):
        env.rollout(2)
    # a float64 source on the float64 env works (the noise is stored as float32)
    net64 = torch.nn.Linear(2 * N, N).double()
    env.transform.set_noise_source(lambda td: net64(td["observation"]).detach())
    assert env.rollout(2)["next", "transition_noise"].dtype == torch.float32


def test_copies_of_an_env_seed_their_own_noise():
    import copy
    import pickle

    env = _seedless_env()
    env.set_seed(4)
    ref = _noise(env)
    for clone in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        clone.set_seed(4)
        env.set_seed(9)  # seeding the original does not reach the copy, nor the reverse
        assert torch.equal(_noise(clone), ref)
        clone.set_seed(4)
        assert not torch.equal(_noise(env), ref)
