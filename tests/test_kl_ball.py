"""``distribution=kl_ball``: DR over TG's uncertainty set (issue 27, method 6), without gym.

Oracles: the closed-form cell KL (:meth:`SigmaPointKernel.kl_to_nominal`) of every drawn kernel is
the radius; a chi-square test of the noise's cells against the kernel's weights; the transform's
draws against :class:`KLBall` called by hand in the documented order (reset: the kernel's normals;
step: the cell uniforms, then the in-cell uniforms). The VectorCollector's equality with the
transform is in ``tests/test_vector_collector.py``, seed groups in ``tests/test_seeds.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from tests.test_noisy_velocity import LinearEnv, N, _register_mock  # noqa: F401  (autouse fixture)
from torchrl_tg.envs import NoisyVelocity
from torchrl_tg.envs.kl_ball import KLBall, kl_ball_scale
from torchrl_tg.modules.sigma_points import cell_index, nominal_cell_probs

#: chi-square quantile 0.9999 with 8 degrees of freedom (K = 9 cells)
CHI2_8_9999 = 31.83


@pytest.mark.parametrize("radius", [0.0, 1e-4, 0.1, 0.5, 2.0])
@pytest.mark.parametrize("k,dim", [(9, 6), (3, 1), (9, 2)])
def test_every_drawn_kernel_is_at_the_radius(radius, k, dim):
    ball = KLBall(radius, k, 0.01)
    if not radius < ball.max_radius(dim):
        pytest.skip("radius not reachable for every direction")
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        logits = ball.draw_logits(g, (dim,))
        assert logits.shape == (dim, k) and logits.dtype == torch.float32
        kl = float(ball.kernel(logits).kl_to_nominal().sum())
        assert abs(kl - radius) <= 1e-6, (kl, radius)


def test_zero_radius_is_the_nominal_kernel():
    ball = KLBall(0.0, 9, 0.01)
    logits = ball.draw_logits(torch.Generator().manual_seed(1), (4,))
    assert torch.equal(logits, ball.nominal_logits.expand(4, 9))
    kernel = ball.kernel(logits)
    assert bool((kernel.kl_to_nominal() == 0).all())
    xi = kernel.sample(generator=torch.Generator().manual_seed(2))
    assert bool((kernel.log_ratio(xi) == 0).all())
    assert torch.allclose(kernel.log_weights.exp(), nominal_cell_probs(9, 0.01).expand(4, 9))


def test_scale_is_a_ray_from_the_nominal():
    """The kernel is softmax(log P_nom + c z) for the normals z drawn first, with c >= 0."""
    ball = KLBall(0.1, 9, 0.01)
    logits = ball.draw_logits(torch.Generator().manual_seed(3), (2,))
    z = torch.empty(2, 9, dtype=torch.float64).normal_(generator=torch.Generator().manual_seed(3))
    n = ball.nominal_logits.double()
    c = kl_ball_scale(n.numpy(), z.numpy(), 0.1)
    assert c > 0
    assert torch.allclose(logits.double(), n + c * z, atol=1e-6)


def test_unreachable_radius_is_refused():
    ball = KLBall(5.0, 9, 0.01)
    with pytest.raises(ValueError, match="kl_radius"):
        ball.check_dim(2, owner="Demo")
    with pytest.raises(ValueError, match="kl_radius"):  # beyond -log P_nom of every cell
        KLBall(50.0, 9, 0.01).draw_logits(torch.Generator().manual_seed(0), (1,))
    with pytest.raises(ValueError, match="kl_radius"):
        KLBall(-0.1, 9, 0.01)
    with pytest.raises(ValueError, match="kl_radius"):
        NoisyVelocity(0.01, "kl_ball", kl_radius=math.nan)
    with pytest.raises(ValueError, match="std"):
        NoisyVelocity(0.0, "kl_ball")
    with pytest.raises(ValueError, match="num_sigma_points"):
        NoisyVelocity(0.01, "kl_ball", num_sigma_points=8)


def test_cell_frequencies_match_the_kernel():
    """The noise's cells follow the kernel's weights (chi-square, each dim, p = 1e-4)."""
    ball = KLBall(0.5, 9, 0.01)
    logits = ball.draw_logits(torch.Generator().manual_seed(4), (3,))
    rows = 20_000
    kernel = ball.kernel(logits.expand(rows, 3, 9))  # the collector's batched draw
    g = torch.Generator().manual_seed(5)
    xi = kernel.sample_from_uniforms(kernel.draw_uniforms((rows, 3), g))
    assert xi.dtype == torch.float32
    cells = cell_index(xi, 9, 0.01)
    weights = ball.kernel(logits).log_weights.exp()
    assert float((weights - nominal_cell_probs(9, 0.01)).abs().max()) > 0.05  # far from the nominal
    for d in range(3):
        counts = torch.bincount(cells[:, d], minlength=9).double()
        expected = rows * weights[d]
        assert float(((counts - expected) ** 2 / expected).sum()) < CHI2_8_9999


def _env(batch_size=(), **kw):
    kw.setdefault("seed", 0)
    return TransformedEnv(LinearEnv(batch_size, max_steps=4), NoisyVelocity(0.01, "kl_ball", **kw))


def test_transform_draws_a_kernel_per_episode_in_the_documented_order():
    env = _env(kl_radius=0.2)
    check_env_specs(env)
    env.transform.set_seed(0)
    td = env.rollout(10, break_when_any_done=False)  # episodes of 4 steps: resets after steps 4, 8
    ball = KLBall(0.2, 9, 0.01)
    g = torch.Generator().manual_seed(0)
    kernels = []
    expected = []
    for t in range(10):
        if t % 4 == 0:
            kernels.append(ball.draw_logits(g, (N,)))
        noise = ball.kernel(kernels[-1]).sample(generator=g)
        expected.append(torch.zeros(N) if t % 4 == 3 else noise)  # the done step applies none
    assert torch.equal(td["next", "transition_noise"], torch.stack(expected))
    assert torch.equal(env.transform.kernel_logits, kernels[-1])
    assert not torch.equal(kernels[0], kernels[1])  # a new episode draws a new kernel
    for logits in kernels:
        assert abs(float(ball.kernel(logits).kl_to_nominal().sum()) - 0.2) <= 1e-6


def test_partial_reset_redraws_only_the_reset_entries():
    env = _env(batch_size=(2,))
    td = env.reset()
    before = env.transform.kernel_logits.clone()
    assert before.shape == (2, N, 9)
    env.reset(td.set("_reset", torch.tensor([[False], [True]])))
    after = env.transform.kernel_logits
    assert torch.equal(after[0], before[0]) and not torch.equal(after[1], before[1])


def test_transform_state_resumes_mid_episode():
    """state_dict carries the generator and the episode's kernel: a copy continues the same noise."""
    env = _env()
    start = env.rollout(2)[-1]["next"].exclude("reward")  # mid-episode (episodes of 4 steps)
    state = env.transform.state_dict()
    assert "kernel_logits" in state["_extra_state"]
    sim = {name: np.array(getattr(env.base_env, name)) for name in ("pos", "vel", "count")}
    torch.manual_seed(0)
    a = env.rollout(2, auto_reset=False, tensordict=start.clone())
    fresh = _env(seed=123)
    fresh.reset()  # another episode's kernel, another stream: both come from the state
    assert not torch.equal(fresh.transform.kernel_logits, state["_extra_state"]["kernel_logits"])
    fresh.transform.load_state_dict(state)
    for name, value in sim.items():
        setattr(fresh.base_env, name, value)
    torch.manual_seed(0)
    b = fresh.rollout(2, auto_reset=False, tensordict=start.clone())
    assert a["next", "transition_noise"].abs().sum() > 0
    assert torch.equal(a["next", "transition_noise"], b["next", "transition_noise"])
    assert torch.equal(a["next", "observation"], b["next", "observation"])
