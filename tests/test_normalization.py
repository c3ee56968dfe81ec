"""Tests of ObservationNormalizer / RewardScaler against per-step loop references of gym's wrappers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_tg.modules import ObservationNormalizer, RewardScaler, RunningMeanStd


class _GymRunningMeanStd:
    """numpy reimplementation of gym's RunningMeanStd, fed one sample at a time."""

    def __init__(self, shape, epsilon=1e-4):
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = epsilon

    def update_one(self, x):
        # gym: update(x[None]) -> batch_mean = x, batch_var = 0, batch_count = 1
        delta = x - self.mean
        tot = self.count + 1
        new_mean = self.mean + delta / tot
        m2 = self.var * self.count + 0.0 + delta**2 * self.count * 1 / tot
        self.mean, self.var, self.count = new_mean, m2 / tot, tot


class TestObservationNormalizer:
    @pytest.mark.parametrize("batch_shapes", [[(7,), (1,), (30,)], [(2, 4), (3, 5)], [()]])
    def test_batch_merge_equals_sequential(self, batch_shapes):
        dim = 3
        norm = ObservationNormalizer(dim)
        ref = _GymRunningMeanStd(dim)
        for i, shape in enumerate(batch_shapes):
            x = torch.randn(*shape, dim, dtype=torch.float64) * (i + 2) + 3 * i
            norm.update(x.float() if i % 2 else x)
            for row in (
                x.reshape(-1, dim).float().double().numpy() if i % 2 else x.reshape(-1, dim).numpy()
            ):
                ref.update_one(row)
        np.testing.assert_allclose(norm.mean.numpy(), ref.mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(norm.var.numpy(), ref.var, rtol=1e-10, atol=1e-12)
        assert math.isclose(norm.count.item(), ref.count, rel_tol=1e-12)

    def test_normalize_forward_and_clip(self):
        norm = ObservationNormalizer(2, clip=3.0)
        norm.update(torch.tensor([[0.0, 10.0], [2.0, 30.0], [4.0, 20.0]]))
        x = torch.tensor([[1.0, 20.0], [100.0, -100.0]])
        ref = ((x.double() - norm.mean) / torch.sqrt(norm.var + 1e-8)).clamp(-3, 3).float()
        torch.testing.assert_close(norm.normalize(x), ref)
        td = TensorDict(observation=x, keep=torch.ones(2), batch_size=[2])
        out = norm(td)
        torch.testing.assert_close(out["observation_normalized"], ref)
        assert torch.equal(out["observation"], x) and torch.equal(out["keep"], torch.ones(2))
        # forward does not update the statistics
        before = norm.mean.clone()
        norm(td)
        assert torch.equal(norm.mean, before)
        assert norm.normalize(x.double()).dtype == torch.float64

    def test_default_clip_is_ten_and_keys(self):
        norm = ObservationNormalizer(1, in_keys=("agent", "obs"), out_keys="o")
        norm.update(torch.zeros(1000, 1))
        td = TensorDict({("agent", "obs"): torch.tensor([[5.0]])}, batch_size=[1])
        assert norm(td)["o"].item() == 10.0
        norm.update(TensorDict({("agent", "obs"): torch.ones(4, 1)}, batch_size=[4]))
        assert norm.count.item() > 1000

    def test_state_dict_roundtrip(self):
        norm = ObservationNormalizer((2, 3))
        norm.update(torch.randn(10, 2, 3) * 4)
        other = ObservationNormalizer((2, 3))
        other.load_state_dict(norm.state_dict())
        x = torch.randn(5, 2, 3)
        torch.testing.assert_close(other.normalize(x), norm.normalize(x))

    def test_bad_input(self):
        with pytest.raises(ValueError, match="shape"):
            ObservationNormalizer(0)
        with pytest.raises(ValueError, match="clip"):
            ObservationNormalizer(2, clip=0.0)
        with pytest.raises(ValueError, match="epsilon"):
            ObservationNormalizer(2, epsilon=-1.0)
        with pytest.raises(ValueError, match="trailing shape"):
            ObservationNormalizer(2).update(torch.zeros(4, 3))

    def test_rms_empty_batch_noop(self):
        rms = RunningMeanStd(2)
        rms.update(torch.zeros(0, 2))
        assert rms.count.item() == pytest.approx(1e-4)


def _reward_loop_reference(batches, gamma, epsilon=1e-8, clip=10.0):
    """Per-step loop of gym<=0.23 NormalizeReward over envs, batch-scaled at the batch's end."""
    rms = _GymRunningMeanStd(())
    returns = None
    outputs = []
    for reward, done in batches:
        reward = reward.numpy().astype(np.float64)[..., 0]  # [*B, T]
        done = done.numpy()[..., 0]
        flat_r = reward.reshape(-1, reward.shape[-1])
        flat_d = done.reshape(-1, done.shape[-1])
        if returns is None:
            returns = np.zeros(flat_r.shape[0])
        for t in range(flat_r.shape[1]):
            for e in range(flat_r.shape[0]):
                returns[e] = returns[e] * gamma + flat_r[e, t]
                rms.update_one(returns[e])
                if flat_d[e, t]:
                    returns[e] = 0.0
        outputs.append(np.clip(reward / np.sqrt(rms.var + epsilon), -clip, clip)[..., None])
    return outputs, rms, returns


class TestRewardScaler:
    @pytest.mark.parametrize("batch", [(), (3,), (2, 2)])
    def test_matches_loop_reference(self, batch):
        gamma = 0.9
        g = torch.Generator().manual_seed(1)
        batches = []
        for T in (6, 4, 9):
            reward = torch.randn(*batch, T, 1, generator=g) * 2 + 1
            done = torch.rand(*batch, T, 1, generator=g) < 0.2
            batches.append((reward, done))
        scaler = RewardScaler(batch, gamma=gamma)
        outs = [scaler.scale(r, d) for r, d in batches]
        ref_outs, ref_rms, ref_returns = _reward_loop_reference(batches, gamma)
        for out, ref in zip(outs, ref_outs, strict=True):
            np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(scaler.var.numpy(), ref_rms.var, rtol=1e-10)
        np.testing.assert_allclose(
            scaler.returns.reshape(-1).numpy(), ref_returns, rtol=1e-10, atol=1e-12
        )

    def test_hand_computed_returns_and_clip(self):
        scaler = RewardScaler((), gamma=0.5, clip=1.0)
        reward = torch.tensor([1.0, 2.0, 4.0, 8.0]).view(4, 1)
        done = torch.tensor([False, True, False, False]).view(4, 1)
        out = scaler.scale(reward, done)
        # returns: 1, 2.5 (episode ends), 4, 10
        assert scaler.returns.item() == 10.0
        rets = np.array([1.0, 2.5, 4.0, 10.0])
        ref = _GymRunningMeanStd(())
        for r in rets:
            ref.update_one(r)
        assert scaler.var.item() == pytest.approx(ref.var)
        assert out.max().item() == 1.0
        # update=False changes nothing
        before = (scaler.var.clone(), scaler.returns.clone())
        scaler.scale(reward, done, update=False)
        assert torch.equal(scaler.var, before[0]) and torch.equal(scaler.returns, before[1])
        scaler.reset_returns()
        assert scaler.returns.item() == 0.0

    def test_tensordict_forward_and_state(self):
        scaler = RewardScaler((2,), gamma=0.99)
        td = TensorDict(
            {
                ("next", "reward"): torch.ones(2, 5, 1),
                ("next", "done"): torch.zeros(2, 5, 1, dtype=torch.bool),
            },
            batch_size=[2, 5],
        )
        out = scaler(td)
        assert out["next", "reward"].shape == (2, 5, 1)
        assert set(scaler.state_dict()) == {"returns", "rms.mean", "rms.var", "rms.count"}
        fresh = RewardScaler((2,), gamma=0.99)
        fresh.load_state_dict(scaler.state_dict())
        assert torch.equal(fresh.returns, scaler.returns)

    @pytest.mark.parametrize("batch", [(), (2,)])
    def test_scale_together_is_each_scalers_own_scale_bitwise(self, batch):
        """A seed group's one recursion over its scalers: each scaler's outputs and state are its own
        ``scale``'s, bit for bit, over batches that carry returns across."""
        g = torch.Generator().manual_seed(3)
        together = [RewardScaler(batch, gamma=0.97) for _ in range(3)]
        alone = [RewardScaler(batch, gamma=0.97) for _ in range(3)]
        for _ in range(3):
            rewards = [torch.randn(*batch, 40, 1, generator=g) * (s + 1) for s in range(3)]
            dones = [torch.rand(*batch, 40, 1, generator=g) < 0.1 for _ in range(3)]
            outs = RewardScaler.scale_together(together, rewards, dones)
            for sc, ref_sc, out, r, d in zip(together, alone, outs, rewards, dones):
                assert torch.equal(out, ref_sc.scale(r, d))
                for (k, v), (_, w) in zip(sc.state_dict().items(), ref_sc.state_dict().items()):
                    assert torch.equal(v, w), k
        assert not torch.equal(together[0].var, together[1].var)
        with pytest.raises(ValueError, match="gamma"):
            RewardScaler.scale_together([RewardScaler(batch, gamma=0.9), RewardScaler(batch)], rewards[:2], dones[:2])
        with pytest.raises(ValueError, match="batch_shape"):
            RewardScaler.scale_together(together[:1], [torch.zeros(5, 7, 1)], [torch.zeros(5, 7, 1, dtype=torch.bool)])

    def test_bad_input(self):
        with pytest.raises(ValueError, match="gamma"):
            RewardScaler((), gamma=1.5)
        scaler = RewardScaler((2,))
        with pytest.raises(ValueError, match="batch_shape"):
            scaler.scale(torch.zeros(3, 4, 1), torch.zeros(3, 4, 1, dtype=torch.bool))
        with pytest.raises(ValueError, match=r"\[\*B, T, 1\]"):
            scaler.scale(torch.zeros(2, 4), torch.zeros(2, 4, dtype=torch.bool))


def test_normalize_cache_follows_updates_and_loads():
    """The cached cast statistics are refreshed by update() and load_state_dict()."""
    norm = ObservationNormalizer(3)
    x = torch.randn(5, 3)
    first = norm.normalize(x)
    norm.update(torch.randn(100, 3) * 4 + 2)
    second = norm.normalize(x)
    assert not torch.allclose(first, second)
    fresh = ObservationNormalizer(3)
    fresh.normalize(x)  # fill its cache with the prior statistics
    fresh.load_state_dict(norm.state_dict())
    torch.testing.assert_close(fresh.normalize(x), second)
    expected = ((x.double() - norm.mean) / torch.sqrt(norm.var + 1e-8)).float().clamp(-10, 10)
    torch.testing.assert_close(second, expected)
