"""Sharper tests of the training side's maths: ``RewardScaler``, ``Trainer.prepare``, ``GroupAdvantage``.

Written for the mutation check (docs/results/mutation/, fifth run): each test kills mutants that the
rest of the selection let live. Small synthetic inputs (no env, no collector) where the code allows.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_tg.modules import RewardScaler


def _rewards(shape=(2, 6, 1), seed=0):
    g = torch.Generator().manual_seed(seed)
    r = torch.randn(shape, generator=g) * 3.0
    d = torch.zeros(shape, dtype=torch.bool)
    d[0, 2] = True
    return r, d


def _returns_by_hand(r, d, gamma, carried):
    """``R_t = r_t + gamma (1 - done_{t-1}) R_{t-1}`` per row, in float64; the last R carried."""
    B, T, _ = r.shape
    out = torch.zeros(B, T, dtype=torch.float64)
    last = carried.clone().reshape(B).double()
    for b in range(B):
        R = float(last[b])
        prev_done = False
        for t in range(T):
            R = float(r[b, t, 0]) + (0.0 if prev_done else gamma * R)
            out[b, t] = R
            prev_done = bool(d[b, t, 0])
        last[b] = R
    return out, last


def test_reward_scaler_scales_by_the_std_of_the_discounted_return():
    """One batch from zero: the running variance is that of the batch's returns merged with the
    prior (count 1e-4 at mean 0, variance 1), the rewards divided by sqrt(var + eps), the last
    returns carried; then a second batch continues the returns from them."""
    r, d = _rewards()
    sc = RewardScaler((2,), gamma=0.9, epsilon=1e-8, clip=math.inf)
    out = sc.scale(r, d)
    R, last = _returns_by_hand(r, d, 0.9, torch.zeros(2))
    x = R.reshape(-1)
    n, prior = x.numel(), 1e-4
    m2 = prior * 1.0 + ((x - x.mean()) ** 2).sum() + x.mean() ** 2 * prior * n / (n + prior)
    var = m2 / (n + prior)
    torch.testing.assert_close(sc.var.double().reshape(()), var, rtol=1e-6, atol=0.0)
    torch.testing.assert_close(sc.returns.reshape(2), last, rtol=1e-12, atol=0.0)
    torch.testing.assert_close(out, (r.double() / torch.sqrt(sc.var.double() + 1e-8)).float(), rtol=1e-6, atol=0.0)
    assert out.dtype == r.dtype and out.shape == r.shape
    r2, d2 = _rewards(seed=1)
    sc.scale(r2, d2)
    R2, last2 = _returns_by_hand(r2, d2, 0.9, last)
    torch.testing.assert_close(sc.returns.reshape(2), last2, rtol=1e-12, atol=0.0)


def test_reward_scaler_clip_epsilon_and_update_flag():
    r = torch.zeros(1, 23, 1)
    r[0, 20], r[0, 21], r[0, 22] = 100.0, -100.0, 0.5  # gamma = 0: the returns are the rewards
    d = torch.zeros_like(r, dtype=torch.bool)
    sc = RewardScaler((1,), gamma=0.0, clip=2.5, epsilon=0.25)
    out = sc.scale(r, d)
    scale = math.sqrt(float(sc.var) + 0.25)
    assert 100.0 / scale > 2.5
    expected = torch.zeros_like(r)
    expected[0, 20], expected[0, 21], expected[0, 22] = 2.5, -2.5, 0.5 / scale
    torch.testing.assert_close(out, expected, rtol=1e-6, atol=0.0)
    var, ret = sc.var.clone(), sc.returns.clone()
    again = sc.scale(r * 2, d, update=False)  # nothing changes, the current variance is used
    assert torch.equal(sc.var, var) and torch.equal(sc.returns, ret)
    torch.testing.assert_close(again[0, 22], torch.tensor([1.0 / scale]), rtol=1e-6, atol=0.0)
    assert RewardScaler((1,)).clip == 10.0 and RewardScaler((1,)).epsilon == 1e-8 and RewardScaler((1,)).gamma == 0.99


def test_reward_scaler_integer_rewards_and_float64():
    sc = RewardScaler((), gamma=0.5)
    out = sc.scale(torch.tensor([[1], [2], [3]]), torch.zeros(3, 1, dtype=torch.bool))
    assert out.dtype == torch.get_default_dtype()
    sc64 = RewardScaler((), gamma=0.5)
    out64 = sc64.scale(torch.tensor([[1.0], [2.0], [3.0]], dtype=torch.float64), torch.zeros(3, 1, dtype=torch.bool))
    assert out64.dtype == torch.float64
    torch.testing.assert_close(out64, torch.tensor([[1.0], [2.0], [3.0]], dtype=torch.float64)
                               / torch.sqrt(sc64.var.double() + 1e-8), rtol=1e-12, atol=0.0)
    torch.testing.assert_close(out, out64.float(), rtol=1e-6, atol=0.0)


def test_reward_scaler_reset_forward_and_keys():
    from tensordict import TensorDict

    r, d = _rewards((2, 5, 1))
    sc = RewardScaler((2,), gamma=0.9)
    ref = RewardScaler((2,), gamma=0.9)
    td = TensorDict({"next": {"reward": r.clone(), "done": d.clone()}}, batch_size=(2, 5))
    sc(td)
    assert torch.equal(td["next", "reward"], ref.scale(r, d))
    assert torch.equal(sc.var, ref.var) and torch.equal(sc.returns, ref.returns)
    sc.reset_returns()
    assert torch.equal(sc.returns, torch.zeros(2, 1, dtype=torch.float64))
    # done given without its trailing dim is expanded to the reward's shape; other keys
    other = RewardScaler((2,), gamma=0.9, in_keys=("r", "d"), out_keys="scaled")
    td2 = TensorDict({"r": r.clone(), "d": d.clone()}, batch_size=(2, 5))
    other(td2)
    assert torch.equal(td2["scaled"], RewardScaler((2,), gamma=0.9).scale(r, d))
    assert torch.equal(td2["r"], r)


@pytest.mark.parametrize("kwargs, match", [
    (dict(gamma=1.5), r"^gamma must be in \[0, 1\], got 1\.5\.$"), (dict(gamma=-0.1), r"^gamma must be in"),
    (dict(epsilon=0.0), r"^epsilon must be a finite number > 0, got 0\.0\.$"), (dict(clip=-1.0), "clip"),
    (dict(epsilon=math.inf), r"^epsilon must be a finite number > 0, got inf\.$"),
    (dict(count_prior=math.inf), r"^count_prior must be a finite number > 0, got inf\.$"),
    (dict(clip=0.0), r"^clip must be a number > 0, got 0\.0\.$"),
])
def test_reward_scaler_refuses_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RewardScaler((2,), **kwargs)
    RewardScaler((2,), gamma=0.0)
    RewardScaler((2,), gamma=1.0, clip=math.inf)


def test_reward_scaler_checks_shapes_with_messages():
    sc = RewardScaler((2,))
    with pytest.raises(ValueError, match=r"^reward must be shaped \[\*B, T, 1\], got \(2, 5, 2\)\.$"):
        sc.scale(torch.zeros(2, 5, 2), torch.zeros(2, 5, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"^reward must be shaped \[\*B, T, 1\], got \(5,\)\.$"):
        sc.scale(torch.zeros(5), torch.zeros(5, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"^reward batch shape \(3,\) does not match batch_shape=\(2,\)\.$"):
        sc.scale(torch.zeros(3, 5, 1), torch.zeros(3, 5, 1, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"^done must have reward's shape \(2, 5, 1\), got \(2, 4, 1\)\.$"):
        sc.scale(torch.zeros(2, 5, 1), torch.zeros(2, 4, 1, dtype=torch.bool))
    RewardScaler(()).scale(torch.zeros(5, 1), torch.zeros(5, 1, dtype=torch.bool))  # [T, 1] for one env


# --- GroupAdvantage.from_estimators


def _gae(**kw):
    from tensordict.nn import TensorDictModule
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    net = TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["state_value"])
    args = dict(gamma=0.99, lmbda=0.95, value_network=net) | kw
    return GAE(**args)


@pytest.mark.parametrize("kw", [
    dict(value_network=None), dict(shifted=True), dict(average_gae=True), dict(deactivate_vmap=True),
    dict(time_dim=-2), dict(skip_existing=True),
], ids=lambda kw: next(iter(kw)))
def test_group_advantage_declines_each_option_it_does_not_cover(kw):
    from torchrl_tg.training.seeds import GroupAdvantage

    assert GroupAdvantage.from_estimators([_gae(), _gae()]) is not None
    assert GroupAdvantage.from_estimators([_gae(**kw), _gae(**kw)]) is None
    assert GroupAdvantage.from_estimators([_gae(), _gae(**kw)]) is None


def test_group_advantage_declines_chunked_value_calls_and_other_classes():
    from torchrl.objectives.value import GAE

    from torchrl_tg.training.seeds import GroupAdvantage

    chunked = _gae()
    chunked.value_chunk_size = 4
    assert GroupAdvantage.from_estimators([_gae(), chunked]) is None
    split = _gae()
    split.num_chunks = 2
    assert GroupAdvantage.from_estimators([_gae(), split]) is None

    class MyGAE(GAE):
        pass

    sub = MyGAE(gamma=0.99, lmbda=0.95, value_network=_gae().value_network)
    assert GroupAdvantage.from_estimators([sub, sub]) is None


@pytest.mark.parametrize("field", ["gamma", "lmbda", "vectorized", "auto_reset_env", "vmap_randomness", "keys",
                                   "in_keys"])
def test_group_advantage_declines_seeds_that_differ(field):
    from tensordict.nn import TensorDictModule

    from torchrl_tg.training.seeds import GroupAdvantage

    other = {
        "gamma": lambda: _gae(gamma=0.9), "lmbda": lambda: _gae(lmbda=0.9),
        "vectorized": lambda: _gae(vectorized=False), "auto_reset_env": lambda: _gae(auto_reset_env=True),
        "vmap_randomness": lambda: _vmap(_gae(), "same"),
        "keys": lambda: _set_keys(_gae(), advantage="adv"),
        "in_keys": lambda: _gae(value_network=TensorDictModule(torch.nn.Linear(3, 1), ["obs"], ["state_value"])),
    }[field]()
    assert GroupAdvantage.from_estimators([_gae(), other]) is None
    assert GroupAdvantage.from_estimators([other, _gae()]) is None


def _vmap(ve, value):
    ve.set_vmap_randomness(value)
    return ve


def _set_keys(ve, **keys):
    ve.set_keys(**keys)
    return ve


def test_group_advantage_joint_estimator_copies_the_seeds_settings():
    from torchrl.objectives.value import GAE

    from torchrl_tg.training.seeds import GroupAdvantage

    seeds = [_set_keys(_gae(gamma=0.97, lmbda=0.9, vectorized=False, auto_reset_env=True), advantage="adv")
             for _ in range(2)]
    group = GroupAdvantage.from_estimators(seeds)
    assert group is not None and group.estimators == seeds and group.keys is seeds[0].tensor_keys
    joint = group.joint
    assert type(joint) is GAE and joint.value_network is None and not joint.differentiable
    assert float(joint.gamma) == pytest.approx(0.97) and float(joint.lmbda) == pytest.approx(0.9)
    assert joint.gamma is not seeds[0].gamma and joint.lmbda is not seeds[0].lmbda
    assert joint.vectorized is False and joint.auto_reset_env is True
    assert joint.tensor_keys.advantage == "adv"
    assert joint.tensor_keys.__dict__ == seeds[0].tensor_keys.__dict__


# --- Trainer.prepare and the seed group's prepare, on stand-ins for the trainer (no env)


class _Estimator:
    def __init__(self):
        self.calls = []

    def __call__(self, batch):
        self.calls.append(torch.is_grad_enabled())
        batch["advantage"] = batch["next", "reward"] * 2.0


def _stand_in(*, scaler=True, schedule=True):
    from types import SimpleNamespace

    param = torch.nn.Parameter(torch.zeros(1))
    return SimpleNamespace(
        lr_schedule=(lambda it: 0.5 / (1 + it)) if schedule else None, iteration=3,
        optimizers={"agent": torch.optim.SGD([param], lr=1.0), "adversary": torch.optim.SGD([param], lr=7.0)},
        reward_scaler=RewardScaler((2,), gamma=0.9) if scaler else None,
        loss=SimpleNamespace(value_estimator=_Estimator()),
    )


def _td(seed=0):
    from tensordict import TensorDict

    r, d = _rewards((2, 6, 1), seed)
    return TensorDict({"next": {"reward": r, "done": d}}, batch_size=(2, 6))


@pytest.mark.parametrize("scale_rewards", [True, False])
@pytest.mark.parametrize("estimate", [True, False])
def test_prepare_sets_the_lr_scales_rewards_and_estimates(scale_rewards, estimate):
    from torchrl_tg.training.trainer import MinibatchUpdater

    trainer = _stand_in()
    batch, raw = _td(), _td()
    out = object.__new__(MinibatchUpdater).prepare(trainer, batch, scale_rewards=scale_rewards, estimate=estimate)
    assert out is batch
    assert trainer.optimizers["agent"].param_groups[0]["lr"] == 0.5 / 4  # the schedule at iteration 3
    assert trainer.optimizers["adversary"].param_groups[0]["lr"] == 7.0  # the agent's only
    ref = RewardScaler((2,), gamma=0.9)
    if scale_rewards:
        assert torch.equal(batch["next", "reward"], ref.scale(raw["next", "reward"], raw["next", "done"]))
        assert torch.equal(trainer.reward_scaler.var, ref.var)
    else:
        assert torch.equal(batch["next", "reward"], raw["next", "reward"])
        assert torch.equal(trainer.reward_scaler.var, ref.var)  # not updated either
    assert trainer.loss.value_estimator.calls == ([False] if estimate else [])
    if estimate:  # the estimator sees the scaled rewards
        assert torch.equal(batch["advantage"], batch["next", "reward"] * 2.0)


def test_prepare_without_a_scaler_or_a_schedule():
    from torchrl_tg.training.trainer import MinibatchUpdater

    trainer = _stand_in(scaler=False, schedule=False)
    batch, raw = _td(), _td()
    object.__new__(MinibatchUpdater).prepare(trainer, batch)
    assert torch.equal(batch["next", "reward"], raw["next", "reward"])
    assert trainer.optimizers["agent"].param_groups[0]["lr"] == 1.0
    assert trainer.loss.value_estimator.calls == [False]


def test_trainer_prepare_forwards_to_its_updater():
    from types import SimpleNamespace

    from torchrl_tg.training.trainer import Trainer

    seen = []
    trainer = object.__new__(Trainer)
    trainer.updater = SimpleNamespace(prepare=lambda t, b, **kw: seen.append((t, b, kw)) or "out")
    assert trainer.prepare("batch", scale_rewards=False, estimate=True) == "out"
    assert seen == [(trainer, "batch", dict(scale_rewards=False, estimate=True))]


class _Member:
    def __init__(self, scaler):
        self.reward_scaler = scaler
        self.calls = []

    def prepare(self, batch, **kw):
        self.calls.append(kw)
        return batch


def _group(members, advantage):
    import contextlib
    from types import SimpleNamespace

    from torchrl_tg.training.seeds import SeedGroupUpdater

    group = object.__new__(SeedGroupUpdater)
    group.members, group.advantage = members, advantage
    group.rng = SimpleNamespace(use=lambda s: contextlib.nullcontext())
    return group


@pytest.mark.parametrize("with_advantage", [False, True])
def test_seed_group_prepare_scales_all_seeds_together(with_advantage):
    members = [_Member(RewardScaler((2,), gamma=0.9)) for _ in range(3)]
    batches = [_td(s) for s in range(3)]
    raws = [_td(s) for s in range(3)]
    seen = []
    group = _group(members, seen.append if with_advantage else None)
    assert group.prepare(None, batches) is batches
    for s, (m, b, raw) in enumerate(zip(members, batches, raws)):
        ref = RewardScaler((2,), gamma=0.9)
        assert torch.equal(b["next", "reward"], ref.scale(raw["next", "reward"], raw["next", "done"])), s
        assert torch.equal(m.reward_scaler.var, ref.var)
        assert m.calls == [dict(scale_rewards=False, estimate=not with_advantage)]
    assert seen == ([batches] if with_advantage else [])


def test_seed_group_prepare_leaves_scaling_to_each_seed_without_a_scaler():
    members = [_Member(RewardScaler((2,), gamma=0.9)), _Member(None)]
    batches = [_td(0), _td(1)]
    raws = [_td(0), _td(1)]
    _group(members, None).prepare(None, batches)
    for m, b, raw in zip(members, batches, raws):
        assert torch.equal(b["next", "reward"], raw["next", "reward"])  # the members' prepare would scale
        assert m.calls == [dict(scale_rewards=True, estimate=True)]


def test_group_advantage_of_one_seed():
    """A group of one estimator is accepted, its joint estimator built from that one."""
    from torchrl_tg.training.seeds import GroupAdvantage

    one = _gae(gamma=0.97)
    group = GroupAdvantage.from_estimators([one])
    assert group is not None and float(group.joint.gamma) == pytest.approx(0.97)
