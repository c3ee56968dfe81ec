"""The fused minibatch objective equals TorchRL's PPO losses (values and gradients)."""

from __future__ import annotations

import pytest
import torch

from torchrl_tg.objectives.fused import FusedPPOObjective
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import make_env, make_loss, make_models


def _setup(env, overrides=()):
    torch.manual_seed(0)
    cfg = compose_config([f"env={env}", *overrides])
    proof = make_env(cfg.env, seed=0)
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof)
    # non-trivial normaliser statistics and a non-zero policy so clipping and ratios matter
    models.normalizer.update(torch.randn(500, proof.observation_spec["observation"].shape[-1]) * 3 + 1)
    loss = make_loss(cfg.algo, cfg.adversary, models)
    from torchrl.collectors import Collector

    collector = Collector(make_env(cfg.env, seed=0), models.actor, frames_per_batch=256,
                          total_frames=256, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    with torch.no_grad():
        loss.value_estimator(batch)
        # perturb the policy until the new/old log-ratios straddle the clip range
        flat = batch.reshape(-1)
        obs_n = models.normalizer.normalize(flat["observation"])
        start = [p.clone() for p in models.policy_head.parameters()]
        for scale in (0.01, 0.02, 0.05, 0.1, 0.2, 0.4):
            for p, p0 in zip(models.policy_head.parameters(), start):
                p.copy_(p0 + scale * torch.randn_like(p))
            fused = _fused(loss, models)
            logp, _ = fused.log_prob_and_entropy(obs_n, flat["action"])
            clipped = ((logp - flat["action_log_prob"]).abs() > 0.2).float().mean()
            if 0.2 < clipped < 0.8:
                break
    return cfg, models, loss, flat


def _fused(loss, models):
    return FusedPPOObjective.from_loss(
        loss, normalizer=models.normalizer, policy_head=models.policy_head, value_head=models.value_head
    )


@pytest.mark.parametrize("env", ["hopper", "cartpole"])
@pytest.mark.parametrize(
    "overrides",
    [(), ("algo.entropy_coeff=0.01",), ("algo.clip_value=null",), ("algo=ac",)],
)
def test_fused_equals_torchrl_loss(env, overrides):
    cfg, models, loss, flat = _setup(env, overrides)
    fused = _fused(loss, models)
    data = fused.gather(flat)
    idx = torch.randperm(flat.numel())[:64]
    params = [p for p in [*models.policy_head.parameters(), *models.value_head.parameters()]]

    ref = loss(flat[idx])
    ref_total = sum(v for k, v in ref.items() if k.startswith("loss_"))
    ref_grads = torch.autograd.grad(ref_total, params)
    out = fused(data, idx)
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    grads = torch.autograd.grad(total, params)

    assert {k for k in out if k.startswith("loss_")} == {k for k in ref.keys() if k.startswith("loss_")}
    for k in out:
        if k.startswith("loss_"):
            torch.testing.assert_close(out[k], ref[k], rtol=1e-5, atol=1e-6)
    if cfg.algo.clip_epsilon is not None:
        torch.testing.assert_close(out["clip_fraction"], ref["clip_fraction"])
        assert 0 < float(out["clip_fraction"]) < 1, "clipping should be active in this test"
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)




@pytest.mark.parametrize("env", ["hopper", "cartpole"])
@pytest.mark.parametrize(
    "overrides",
    [
        ("algo=tg_ppo",),
        ("algo=tg_ppo", "adversary.state_correction=true", "algo.entropy_coeff=0.01"),
        ("algo=tg_ac",),
        ("algo=tg_pg",),
        ("algo=ac",),
        ("algo=pg",),
        ("algo=tg_ppo", "adversary.ratio_mode=thesis"),
    ],
)
def test_fused_equals_tg_loss(env, overrides):
    """Agent and adversary parts equal TGPPOLoss (and TGAC/TGPG) with a non-nominal adversary."""
    cfg, models, loss, flat = _setup(env, overrides)
    if models.adversary is not None:
        with torch.no_grad():
            for p in models.adversary.parameters():
                p.add_(0.3 * torch.randn_like(p))
        # recompute ratios and ratio-weighted advantages with the perturbed adversary
        for key in ("log_transition_ratio", "advantage"):
            flat.del_(key) if key in flat.keys() else None
        batch = flat.reshape(1, -1)
        with torch.no_grad():
            loss.value_estimator(batch)
        flat = batch.reshape(-1)
    fused = _fused(loss, models)
    data = fused.gather(flat)
    idx = torch.randperm(flat.numel())[:64]
    ref = loss(flat[idx])
    out = fused(data, idx)
    loss_keys = {k for k in ref.keys() if k.startswith("loss_")}
    assert {k for k in out if k.startswith("loss_")} == loss_keys
    params = [*models.policy_head.parameters(), *models.value_head.parameters()]
    if models.adversary is not None:
        params += list(models.adversary.parameters())
        for k in ("ratio_mean", "ratio_max", "kl"):
            torch.testing.assert_close(out[k], ref[k], rtol=1e-5, atol=1e-6)
        assert float(ref["kl"]) > 0
    for k in loss_keys:
        torch.testing.assert_close(out[k], ref[k], rtol=1e-5, atol=1e-6)
    total = sum(out[k] for k in loss_keys)
    ref_total = sum(ref[k] for k in loss_keys)
    for g, r in zip(torch.autograd.grad(total, params, allow_unused=True),
                    torch.autograd.grad(ref_total, params, allow_unused=True)):
        if r is None:
            assert g is None or (g == 0).all()
        else:  # thesis-mode ratios reach ~1e2, so float32 rounding scales with the gradient
            torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6 + 1e-5 * float(r.abs().max()))
