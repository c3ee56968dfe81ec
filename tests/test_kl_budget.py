"""The KL budget: dual ascent on log beta (torchrl_tg.objectives.kl_budget) and its trainer wiring."""

from __future__ import annotations

import pytest
import torch

from torchrl_tg.objectives.kl_budget import (
    KLBudgetController,
    kl_budget_target,
    recommended_ratio_clip,
)
from torchrl_tg.tabular.dual import kl_penalized_backup, kl_robust_backup
from torchrl_tg.training.config import ConfigError, compose_config, validate_config

TINY = ["collector.frames_per_batch=128", "collector.total_frames=256", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
        "logger=none", "logger.progress_bar=false"]


# ------------------------------------------------------------------------------ the controller
def test_beta_moves_the_right_way_and_stays_in_bounds():
    beta = torch.tensor(1.0)
    ctl = KLBudgetController(beta, kl_target=0.01, lr=0.1, beta_min=0.5, beta_max=2.0)
    assert ctl.step(0.01) == pytest.approx(1.0)  # on target: no move
    up = ctl.step(0.02)  # KL above target: error log 2
    assert up == pytest.approx(2 ** 0.1) and float(beta) == pytest.approx(up)
    down = ctl.step(0.005)  # KL below target: error log 1/2, back exactly (symmetric)
    assert down == pytest.approx(1.0, rel=1e-6)
    assert ctl.step(0.0) == pytest.approx(10 ** -0.1)  # no KL: the clipped error -log 10
    for _ in range(100):
        ctl.step(1.0)  # far above: capped relative error, then the upper bound
    assert float(beta) == pytest.approx(2.0)
    for _ in range(100):
        ctl.step(0.0)
    assert float(beta) == pytest.approx(0.5)
    assert ctl.step(float("nan")) == pytest.approx(0.5)  # skipped


def test_log_error_is_clipped_symmetrically():
    beta = torch.tensor(1.0)
    ctl = KLBudgetController(beta, kl_target=0.01, lr=0.01, max_error_ratio=3.0)
    assert ctl.step(10.0) == pytest.approx(3 ** 0.01)  # 1000x the target counts as 3x
    assert ctl.step(1e-6) == pytest.approx(1.0)  # 1e-4 of the target counts as 1/3: back exactly
    with pytest.raises(ValueError, match="max_error_ratio"):
        KLBudgetController(beta, kl_target=0.01, max_error_ratio=1.0)


def test_hook_steps_only_on_adversary_turns_and_names_a_missing_key():
    beta = torch.tensor(1.0)
    ctl = KLBudgetController(beta, kl_target=0.1, lr=0.5)
    ctl(None, {"kl": torch.tensor(1.0)}, False)
    assert float(beta) == 1.0 and ctl.steps == 0
    ctl(None, {"kl": torch.tensor(0.2)}, True)
    assert float(beta) == pytest.approx(2 ** 0.5) and ctl.steps == 1
    with pytest.raises(KeyError, match="'kl'"):
        ctl(None, {"loss_objective": torch.tensor(0.0)}, True)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"kl_target": 0.0}, "kl_target"), ({"kl_target": -1.0}, "kl_target"),
     ({"kl_target": 0.1, "lr": 0.0}, "lr"), ({"kl_target": 0.1, "beta_min": 2.0, "beta_max": 1.0}, "beta_min")],
)
def test_controller_refuses_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KLBudgetController(torch.tensor(1.0), **kwargs)
    with pytest.raises(TypeError, match="buffer"):
        KLBudgetController(1.0, kl_target=0.1)


def test_per_dim_target():
    assert kl_budget_target(0.01, per_dim=True, velocity_dim=6) == pytest.approx(0.06)
    with pytest.raises(ValueError, match="velocity_dim"):
        kl_budget_target(0.01, per_dim=True)


# ------------------------------------------------- known optimum: the KL-constrained adversary
def _problem():
    p = torch.tensor([0.05, 0.15, 0.3, 0.3, 0.15, 0.05], dtype=torch.float64)
    g = torch.tensor([1.0, 0.8, 0.3, -0.1, -0.5, -2.0], dtype=torch.float64)  # the adversary's cost
    return p, g


def _kl(q, p):
    return float((q * (q / p).log()).sum())


@pytest.mark.parametrize("radius", [0.01, 0.05, 0.3])
def test_dual_ascent_with_exact_inner_adversary_finds_the_multiplier(radius):
    """Inner problem solved exactly (q_beta ~ p exp(-g / beta)); beta must reach lambda* of the
    KL-constrained problem min_{KL(q||p) <= radius} q.g, where KL(q_beta* || p) = radius."""
    p, g = _problem()
    _, q_star, lam = kl_robust_backup(p, g, radius, return_multiplier=True)
    beta = torch.tensor(1.0, dtype=torch.float64)
    ctl = KLBudgetController(beta, kl_target=radius, lr=0.05, beta_min=1e-4, beta_max=1e4)
    for _ in range(3000):
        _, q = kl_penalized_backup(p, g, float(beta))
        ctl.step(_kl(q, p))
    assert float(beta) == pytest.approx(float(lam), rel=1e-4)
    _, q = kl_penalized_backup(p, g, float(beta))
    assert _kl(q, p) == pytest.approx(radius, rel=1e-4)
    assert torch.allclose(q, q_star, atol=1e-5)


def test_dual_ascent_with_a_gradient_adversary_tracks_the_budget():
    """Two time scales, as in training: the adversary's logits descend q.g + beta KL(q||p) by SGD
    while the controller adapts beta after each step; both settle at the constrained optimum."""
    p, g = _problem()
    radius = 0.05
    _, q_star, lam = kl_robust_backup(p, g, radius, return_multiplier=True)
    logits = p.log().clone().requires_grad_(True)
    opt = torch.optim.SGD([logits], lr=0.5)
    beta = torch.tensor(2.0, dtype=torch.float64)
    ctl = KLBudgetController(beta, kl_target=radius, lr=0.01)
    for _ in range(6000):
        q = torch.softmax(logits, 0)
        kl = (q * (q.log() - p.log())).sum()
        loss = (q * g).sum() + beta * kl
        opt.zero_grad()
        loss.backward()
        opt.step()
        ctl.step(kl.detach())
    q = torch.softmax(logits.detach(), 0)
    assert _kl(q, p) == pytest.approx(radius, rel=0.02)
    assert float(beta) == pytest.approx(float(lam), rel=0.05)
    assert torch.allclose(q, q_star, atol=5e-3)


# --------------------------------------------------------------------------------- the config
def test_config_fields_are_validated():
    cfg = compose_config(["algo=tg_ppo", "env=cartpole", "adversary.kl_target=0.01"])
    validate_config(cfg)
    for bad, field in [("adversary.kl_target=-0.1", "adversary.kl_target"),
                       ("adversary.kl_lr=0", "adversary.kl_lr"),
                       ("adversary.beta_max=1e-4", "adversary.beta_max"),
                       ("adversary.estimate_refresh=never", "adversary.estimate_refresh"),
                       ("adversary.alternation=sometimes", "adversary.alternation"),
                       ("adversary.ess_warning=2", "adversary.ess_warning")]:
        cfg = compose_config(["algo=tg_ppo", "env=cartpole", "adversary.kl_target=0.01", bad])
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            validate_config(cfg)


# ---------------------------------------------------------------------------- in the trainer
def _betas(overrides, batches=2):
    import tempfile

    from torchrl_tg.training.build import from_config

    torch.manual_seed(0)
    cfg = compose_config(["env=cartpole", "algo=tg_ppo", *TINY, *overrides])
    validate_config(cfg)
    trainer, models = from_config(cfg, tempfile.mkdtemp())
    out = []
    try:
        for _ in range(batches):
            m = trainer.step()
            out.append(m["adversary/beta"])
    finally:
        trainer.close()
    params = torch.cat([p.detach().reshape(-1) for p in models.adversary.parameters()])
    return out, params, trainer


@pytest.mark.parametrize("kind", ["fused", "loss_module"])
def test_beta_schedule_reaches_the_update_path(kind):
    """A strong controller moves beta; the adversary's update differs from one at the fixed beta."""
    fused = f"algo.fused_update={'true' if kind == 'fused' else 'false'}"
    adapted, p_adapted, _ = _betas([fused, "adversary.kl_target=1e-5", "adversary.kl_lr=0.5"])
    fixed, p_fixed, _ = _betas([fused, "adversary.kl_target=null"])
    assert fixed == [1.0, 1.0]
    assert adapted[0] > 2.0 and adapted[1] > adapted[0]  # KL far above a tiny target: beta grows
    assert not torch.allclose(p_adapted, p_fixed)


def test_fused_and_loss_module_paths_agree_with_a_beta_schedule():
    """Both paths read one buffer: the same beta trajectory (here falling from 1 to ~0.05 over two
    batches) and the same adversary. The KL itself is computed in float32 by the fused path and in
    float64 by the loss module, hence the tolerance."""
    common = ["adversary.kl_target=1e-3", "adversary.kl_lr=0.2"]
    b_fused, p_fused, _ = _betas(["algo.fused_update=true", *common])
    b_module, p_module, _ = _betas(["algo.fused_update=false", *common])
    assert b_module[-1] < 0.1
    assert b_fused == pytest.approx(b_module, rel=1e-3)
    assert torch.allclose(p_fused, p_module, rtol=1e-5, atol=1e-6)


def test_controller_steps_once_per_adversary_turn():
    from torchrl_tg.objectives.kl_budget import KLBudgetController as Ctl

    _, _, trainer = _betas(["adversary.kl_target=0.01", "adversary.update_every=2"], batches=1)
    (ctl,) = [op for op in trainer._hooks["after_minibatch"] if isinstance(op, Ctl)]
    assert ctl.steps == 2 * 4 // 2  # 2 epochs x 4 minibatches, the adversary on every 2nd


def test_beta_is_checkpointed_and_resumed_exactly(tmp_path):
    from torchrl_tg.training.job import run

    ovr = ["env=cartpole", "algo=tg_ppo", *TINY, "adversary.kl_target=1e-4", "adversary.kl_lr=0.05"]
    run(compose_config(ovr), tmp_path / "straight")
    run(compose_config([*ovr, "stop_after_frames=128"]), tmp_path / "resumed")
    run(compose_config([*ovr, f"resume={tmp_path / 'resumed'}"]), tmp_path / "resumed")
    a = torch.load(tmp_path / "straight" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "checkpoints" / "last.pt", weights_only=True)
    assert a["extra"]["beta"] != 1.0
    assert a["extra"]["beta"] == b["extra"]["beta"]
    for k, v in a["models"]["adversary"].items():
        assert torch.equal(v, b["models"]["adversary"][k]), k


def test_recommended_ratio_clip_bounds_the_horizon_product():
    from torchrl_tg.objectives.diagnostics import estimator_horizon, horizon_log_products

    gamma, lmbda, cap = 0.99, 0.95, 10.0
    c = recommended_ratio_clip(gamma, lmbda, max_product=cap)
    h = estimator_horizon(gamma, lmbda)
    assert c ** h == pytest.approx(cap)
    gen = torch.Generator().manual_seed(0)
    log_ratio = 2.0 * torch.randn(4, 300, 1, generator=gen)  # heavy ratios, up to e^8 per step
    done = torch.rand(4, 300, 1, generator=gen) < 0.01
    unclipped = horizon_log_products(log_ratio, done, h).exp()
    clipped = horizon_log_products(log_ratio, done, h, ratio_clip=c).exp()
    assert float(unclipped.max()) > 1e6
    assert float(clipped.max()) <= cap * (1 + 1e-9)
    with pytest.raises(ValueError, match="max_product"):
        recommended_ratio_clip(gamma, lmbda, max_product=1.0)


def test_per_dim_budget_from_the_config():
    from torchrl_tg.objectives.kl_budget import KLBudgetController as Ctl

    _, _, trainer = _betas(["adversary.kl_target=0.01", "adversary.kl_per_dim=true"], batches=1)
    (ctl,) = [op for op in trainer._hooks["after_minibatch"] if isinstance(op, Ctl)]
    d = trainer.loss.adversary_network.velocity_dim
    assert d >= 2 and ctl.kl_target == pytest.approx(0.01 * d)


def test_fixed_beta_registers_no_controller():
    from torchrl_tg.objectives.kl_budget import KLBudgetController as Ctl

    betas, _, trainer = _betas(["adversary.beta=0.7", "adversary.kl_target=null"], batches=1)
    assert betas == [pytest.approx(0.7)]
    assert not [op for op in trainer._hooks["after_minibatch"] if isinstance(op, Ctl)]
