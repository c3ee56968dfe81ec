"""The fused minibatch objective equals TorchRL's PPO losses (values and gradients)."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.objectives import ClipPPOLoss, KLPENPPOLoss

from torchrl_tg.objectives import TGPGLoss
from torchrl_tg.objectives.fused import FusedPPOObjective, UnsupportedByFusedUpdate
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import make_collector, make_env, make_loss, make_models


def _setup(env, overrides=()):
    torch.manual_seed(0)
    cfg = compose_config([f"env={env}", *overrides])
    proof = make_env(cfg.env, seed=0)
    models = make_models(cfg.algo, cfg.adversary, cfg.env, proof)
    # non-trivial normaliser statistics and a non-zero policy so clipping and ratios matter
    models.normalizer.update(torch.randn(500, proof.observation_spec["observation"].shape[-1]) * 3 + 1)
    loss = make_loss(cfg.algo, cfg.adversary, models)
    # VectorCollector: the batch of TorchRL's Collector over make_env(cfg.env, seed=0), bitwise
    # (tests/test_vector_collector.py), at a quarter of the cost
    collector_cfg = OmegaConf.merge(cfg.collector, {"backend": "vector", "num_envs": 1, "frames_per_batch": 256})
    collector = make_collector(collector_cfg, cfg.env, models.actor, seed=0, total_frames=256)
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
        # move the critic off the values stored at collection until the value clip binds for part of
        # the batch (an unmoved critic gives clipped == unclipped, so the clip would go untested)
        if cfg.algo.get("clip_value") is not None:
            start = [p.clone() for p in models.value_head.parameters()]
            for scale in (0.001, 0.003, 0.01, 0.03, 0.1, 0.3):
                for p, p0 in zip(models.value_head.parameters(), start):
                    p.copy_(p0 + scale * torch.randn_like(p))
                if 0.2 < _value_clip_fraction(cfg, models, flat) < 0.8:
                    break
    return cfg, models, loss, flat


def _value_clip_fraction(cfg, models, flat):
    """The fraction of the batch whose new value lies outside the clip around the stored one."""
    with torch.no_grad():
        value = models.value_head(models.normalizer.normalize(flat["observation"]))
    return float(((value - flat["state_value"]).abs() > cfg.algo.clip_value).float().mean())


def _fused(loss, models):
    return FusedPPOObjective.from_loss(
        loss, normalizer=models.normalizer, policy_head=models.policy_head, value_head=models.value_head
    )


@pytest.mark.parametrize("env", ["hopper", "cartpole"])
@pytest.mark.parametrize(
    "overrides",
    [(), ("algo.entropy_coeff=0.01",), ("algo.clip_value=null",), ("algo=ac",),
     ("algo.loss_critic_type=smooth_l1",), ("algo.loss_critic_type=l1", "algo.clip_value=0.01")],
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
    if cfg.algo.get("clip_value") is not None:
        assert 0 < _value_clip_fraction(cfg, models, flat[idx]) < 1, "the value clip should bind in this test"
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)




@pytest.mark.parametrize("env", ["hopper", "cartpole"])
@pytest.mark.parametrize(
    "overrides",
    [
        ("algo=tg_ppo",),
        # nominal collection: the state weights, transition ratios and ESS are the estimator's
        # (adversarial collection, the default, writes ones and zeros for them)
        ("algo=tg_ppo", "adversary.collection=nominal", "adversary.state_correction=true",
         "algo.entropy_coeff=0.01"),
        ("algo=tg_ac", "adversary.collection=nominal"),
        ("algo=tg_pg", "adversary.collection=nominal"),
        ("algo=ac",),
        ("algo=pg",),
        ("algo=tg_ppo", "adversary.ratio_mode=thesis", "adversary.collection=nominal"),
        ("algo=tg_ppo", "algo.loss_critic_type=smooth_l1", "adversary.collection=adversarial"),
    ],
)
def test_fused_equals_tg_loss(env, overrides):
    """Agent and adversary parts equal TGPPOLoss (and TGAC/TGPG) with a non-nominal adversary.

    With state correction the state weights must vary (a fused path that weighted the advantage
    wrongly would otherwise pass), and with nominal collection the ESS must be below 1.
    """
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
        for k in ("ratio_mean", "ratio_max", "kl"):  # (ess: the fused path's is the batch's)
            torch.testing.assert_close(out[k], ref[k], rtol=1e-5, atol=1e-6)
        assert float(ref["kl"]) > 0
        if cfg.adversary.collection == "nominal":
            assert float(ref["ess"]) < 0.99, "the transition ratios should vary in this test"
        if cfg.adversary.state_correction:
            assert float(flat["state_weight"].std()) > 0.05, "the state weights should vary in this test"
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


#: nominal collection with state correction: the state weights and cumulative ratios vary (under
#: adversarial collection, the default, they are ones, and a test of their keys or weights is vacuous)
NOMINAL_WEIGHTED = ("adversary.collection=nominal", "adversary.state_correction=true")


def _perturbed_tg_setup(env="cartpole", overrides=()):
    cfg, models, loss, flat = _setup(env, ("algo=tg_ppo", *overrides))
    with torch.no_grad():
        for p in models.adversary.parameters():
            p.add_(0.3 * torch.randn_like(p))
    flat = flat.exclude("log_transition_ratio", "advantage")
    batch = flat.reshape(1, -1)
    with torch.no_grad():
        loss.value_estimator(batch)
    return cfg, models, loss, batch.reshape(-1)


def _assert_same(fused, loss, data, flat, idx, params):
    out, ref = fused(data, idx), loss(flat[idx])
    keys = {k for k in ref.keys() if k.startswith("loss_")}
    assert {k for k in out if k.startswith("loss_")} == keys
    for k in keys:
        torch.testing.assert_close(out[k], ref[k], rtol=1e-5, atol=1e-6, msg=k)
    total, ref_total = sum(out[k] for k in keys), sum(ref[k] for k in keys)
    for g, r in zip(torch.autograd.grad(total, params), torch.autograd.grad(ref_total, params)):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)
    return out


def test_beta_written_to_the_loss_reaches_the_fused_path():
    """A beta schedule on the loss (in place, by assignment, or a new tensor) reaches the fused path,
    and moves ``loss_adversary`` by exactly ``d beta * mean(w (1 - done) KL)`` (varying state weights)."""
    cfg, models, loss, flat = _perturbed_tg_setup(overrides=NOMINAL_WEIGHTED)
    assert float(flat["state_weight"].std()) > 0.05
    fused = _fused(loss, models)
    data = fused.gather(flat)
    params = [*models.policy_head.parameters(), *models.value_head.parameters(),
              *models.adversary.parameters()]
    opt = torch.optim.SGD(params, lr=1e-3)
    for idx in torch.randperm(flat.numel()).split(64)[:3]:  # mid-training: a few fused steps first
        opt.zero_grad()
        out = fused(data, idx)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
    idx = torch.randperm(flat.numel())[:64]
    before = _assert_same(fused, loss, data, flat, idx, params)["loss_adversary"].detach()
    # what a dual-ascent controller on log beta does: an in-place write to the buffer
    beta0 = float(loss.beta)
    loss.beta.mul_(7.0)
    after = _assert_same(fused, loss, data, flat, idx, params)["loss_adversary"].detach()
    adv = models.adversary
    with torch.no_grad():  # d loss_adversary / d beta = mean(w (1 - done) KL)
        kl = adv.kl_from_cell_log_probs(
            adv.cell_log_probs(adv.logits_from_input(data["adversary_input"][idx])),
            data["log_nominal_cell"],
        )
        kl_term = (data["adversary_weight"][idx] * kl).mean()
    # the difference of two float32 losses of ~1 (0.70 -> 1.60): ~1e-7 relative rounding (0 measured
    # here), so 1e-5 has a margin of ~100 and still fails a KL weight off by 1e-3
    assert float(after - before) == pytest.approx(6 * beta0 * float(kl_term), rel=1e-5)
    assert float(after - before) > 0
    loss.beta = 0.01  # TorchRL's schedulable-buffer assignment (in place)
    _assert_same(fused, loss, data, flat, idx, params)
    loss.beta = torch.tensor(3.0)  # a new tensor replaces the buffer
    out = _assert_same(fused, loss, data, flat, idx, params)
    assert not torch.allclose(out["loss_adversary"], before)


def test_set_keys_reaches_the_fused_path():
    """Renamed keys are read under their new names, the state weight and cumulative ratio included
    (nominal collection with state correction, where both vary and change the outputs)."""
    cfg, models, loss, flat = _perturbed_tg_setup(overrides=NOMINAL_WEIGHTED)
    keys = loss.tensor_keys
    assert float(flat[keys.state_weight].std()) > 0.05 and float(flat[keys.log_cumulative_ratio].std()) > 0.05
    idx = torch.randperm(flat.numel())[:64]
    ref = _fused(loss, models)(_fused(loss, models).gather(flat), idx)
    renamed = {
        "advantage": "A", "value_target": "G", "sample_log_prob": "old_logp",
        "state_weight": "w", "transition_advantage": "psi", "log_transition_ratio": "log_rho",
        "log_cumulative_ratio": "log_W", "transition_noise": ("next", "xi"),
    }
    fused = _fused(loss, models)  # built before the renaming: keys are read from the loss per call
    loss.set_keys(**renamed)
    defaults = type(loss).default_keys()
    for name, new in renamed.items():
        flat.rename_key_(getattr(defaults, name), new)
    data = fused.gather(flat)
    out = fused(data, idx)
    for k in ("loss_objective", "loss_critic", "loss_adversary", "ratio_mean", "kl", "ess"):
        torch.testing.assert_close(out[k], ref[k], rtol=0, atol=0, msg=k)
    assert float(ref["ess"]) < 0.99
    params = [*models.policy_head.parameters(), *models.value_head.parameters(),
              *models.adversary.parameters()]
    _assert_same(fused, loss, data, flat, idx, params)


def _models(env):
    cfg = compose_config([f"env={env}", "algo=tg_ppo"])
    models = make_models(cfg.algo, cfg.adversary, cfg.env, make_env(cfg.env, seed=0))
    return cfg, models


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda m: ClipPPOLoss(m.actor, m.critic, clip_epsilon=(0.2, 0.28)), "asymmetric clip_epsilon"),
        (lambda m: ClipPPOLoss(m.actor, m.critic, reduction="sum"), "reduction='sum'"),
        (lambda m: ClipPPOLoss(m.actor, m.critic, delay_actor=True), "delay_actor"),
        (lambda m: ClipPPOLoss(m.actor, m.critic, max_importance_ratio=10.0), "max_importance_ratio"),
        (lambda m: ClipPPOLoss(m.actor, m.critic, normalize_advantage_exclude_dims=(-1,)),
         "normalize_advantage_exclude_dims"),
        (lambda m: KLPENPPOLoss(m.actor, m.critic), "loss class KLPENPPOLoss"),
        (lambda m: TGPGLoss(m.actor, None, m.adversary), "without a critic"),
        (lambda m: _with(ClipPPOLoss(m.actor, m.critic), loss_critic_type="huber"),
         "algo.loss_critic_type=huber"),
        (lambda m: ClipPPOLoss(_tanh_actor(m), m.critic), "distribution_class=TanhNormal"),
    ],
)
def test_unsupported_options_are_refused_by_name(build, match):
    _, models = _models("hopper")
    loss = build(models)
    with pytest.raises(UnsupportedByFusedUpdate, match=match) as info:
        _fused(loss, models)
    assert "algo.fused_update=false" in str(info.value)


def _with(loss, **attrs):
    for k, v in attrs.items():
        setattr(loss, k, v)
    return loss


def _tanh_actor(models):
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.modules import ProbabilisticActor, TanhNormal

    head = TensorDictModule(models.policy_head, ["observation_normalized"], ["loc", "scale"])
    return ProbabilisticActor(TensorDictSequential(models.normalizer, head), in_keys=["loc", "scale"],
                              distribution_class=TanhNormal, return_log_prob=True)


def test_heads_must_be_the_losses_modules():
    cfg, models = _models("cartpole")
    loss = make_loss(cfg.algo, cfg.adversary, models)
    with pytest.raises(ValueError, match="not the loss's critic"):
        FusedPPOObjective.from_loss(loss, normalizer=models.normalizer, policy_head=models.policy_head,
                                    value_head=torch.nn.Linear(4, 1))
    with pytest.raises(ValueError, match="not the loss's actor"):
        FusedPPOObjective.from_loss(loss, normalizer=models.normalizer, policy_head=models.value_head,
                                    value_head=models.value_head)
    with pytest.raises(TypeError, match="'policy'.*Accepted keyword arguments"):
        FusedPPOObjective(loss, normalizer=models.normalizer, policy=models.policy_head,
                          value_head=models.value_head)


@pytest.mark.parametrize("env", ["hopper", "cartpole"])
@pytest.mark.parametrize("collection", ["nominal", "adversarial"])
def test_fused_equals_tg_loss_with_the_adversary_clip(env, collection):
    """``adversary.clip_epsilon``: the adversary moved after the batch was prepared, so its ratio to
    the batch's p~ straddles the clip; both paths give the same loss and adversary gradient."""
    cfg, models, loss, flat = _perturbed_tg_setup(
        env, (f"adversary.collection={collection}", "adversary.clip_epsilon=0.1"))
    fused = _fused(loss, models)
    data = fused.gather(flat)
    with torch.no_grad():
        for p in models.adversary.parameters():
            p.add_(0.1 * torch.randn_like(p))
    idx = torch.randperm(flat.numel())[:128]
    params = list(models.adversary.parameters())
    ref = loss.loss_adversary(flat[idx])
    out = fused.adversary_loss(data, idx)
    torch.testing.assert_close(out["loss_adversary"], ref["loss_adversary"], rtol=1e-5, atol=1e-6)
    for g, r in zip(torch.autograd.grad(out["loss_adversary"], params),
                    torch.autograd.grad(ref["loss_adversary"], params)):
        # the KL is float32 in the fused path and float64 in the loss module (as above)
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6 + 1e-4 * float(r.abs().max()))
    # the clip is active on some rows and not others
    adv_out = models.adversary(flat[idx].select(*models.adversary.in_keys, strict=False))
    r = (adv_out["transition_log_prob"] - flat[idx]["transition_log_prob"]).exp()
    outside = ((r - 1).abs() > 0.1).float().mean()
    assert 0 < float(outside) < 1
