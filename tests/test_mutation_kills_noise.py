"""``envs/noise.py``'s ``noise_from_source``: which error a failing or malformed source raises.

Written for the mutation check (docs/results/mutation/): the default observation key and the
dtype-error test decide between the DoubleToFloat hint and the source's own error.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_tg.envs.noise import draw_velocity_noise, noise_from_source, noise_scales


def _failing(message):
    def source(td):
        raise RuntimeError(message)

    return source


@pytest.mark.parametrize("message", ["expected scalar type Float but found Half",
                                     "mat1 and mat2 must have the same dtype",
                                     "found Double"])
def test_dtype_failure_on_a_float64_observation_names_double_to_float(message):
    td = TensorDict({"observation": torch.zeros(2, 3, dtype=torch.float64)}, [2])
    with pytest.raises(ValueError, match="DoubleToFloat"):
        noise_from_source(_failing(message), td, (2, 1), owner="NoisyVelocity")


def test_other_failures_are_the_sources_own():
    td = TensorDict({"observation": torch.zeros(2, 3, dtype=torch.float64)}, [2])
    with pytest.raises(RuntimeError, match="out of memory"):
        noise_from_source(_failing("out of memory"), td, (2, 1), owner="NoisyVelocity")
    # no observation at all: the source's error, not a KeyError
    with pytest.raises(RuntimeError, match="expected scalar type"):
        noise_from_source(_failing("expected scalar type Double"), TensorDict({}, [2]), (2, 1),
                          owner="NoisyVelocity")


def test_wrong_shape_message_names_the_batch():
    td = TensorDict({"observation": torch.zeros(2, 3)}, [2])
    with pytest.raises(ValueError, match=r"\(\[\*batch, D\] with D=1 velocity dims\)"):
        noise_from_source(lambda td: torch.zeros(2, 2), td, (2, 1), owner="NoisyVelocity")
    with pytest.raises(ValueError, match=r"got \(2, 2\)\.$"):
        noise_from_source(lambda td: torch.zeros(2, 2), td, (2, 1), owner="NoisyVelocity")
    with pytest.raises(ValueError, match=r"got <class 'list'>\.$"):
        noise_from_source(lambda td: [0.0, 0.0], td, (2, 1), owner="NoisyVelocity")
    out = noise_from_source(lambda td: torch.ones(2, 1, dtype=torch.float64), td, (2, 1), owner="x")
    assert out.dtype == torch.float32 and torch.equal(out, torch.ones(2, 1))


@pytest.mark.parametrize("distribution", ["gaussian", "uniform"])
def test_draws_are_float32_whatever_the_default_dtype(distribution):
    std, half_width = noise_scales(0.1)
    ref = draw_velocity_noise(distribution, std, half_width, (4, 2), torch.Generator().manual_seed(3))
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        out = draw_velocity_noise(distribution, std, half_width, (4, 2), torch.Generator().manual_seed(3))
    finally:
        torch.set_default_dtype(default)
    assert out.dtype == torch.float32 and torch.equal(out, ref)


# --- fourth run: the argument checks' edges and their messages with the default names


def test_check_noise_config_edges_and_default_names():
    """``std`` 0 and below 1 are accepted; a negative one and an unknown distribution are named with
    the default argument names (``std``, ``distribution``)."""
    from torchrl_tg.envs.noise import NOISE_DISTRIBUTIONS, check_noise_config

    assert check_noise_config(0, "gaussian", owner="Demo") == 0.0
    assert check_noise_config(0.5, "uniform", owner="Demo") == 0.5
    with pytest.raises(ValueError, match=r"^Demo: std must be a finite number >= 0, got -1\.0\.$"):
        check_noise_config(-1, "gaussian", owner="Demo")
    with pytest.raises(ValueError, match=r"^Demo: distribution must be one of "):
        check_noise_config(0.1, "laplace", owner="Demo")
    assert "laplace" not in NOISE_DISTRIBUTIONS


class _Source:
    def __init__(self, std):
        self.std = std

    def __call__(self, td):
        return None


def test_check_noise_source_compares_the_stated_std_within_1e_6():
    """``None`` and a callable without a ``std`` pass; a source stating a ``std`` within 1e-6
    (relative) of the env's passes, also when the env states none; one further off is refused,
    named with the default argument name; a non-callable is refused."""
    from torchrl_tg.envs.noise import check_noise_source

    assert check_noise_source(None, owner="Demo", std=0.1) is None

    def plain(td):
        return None

    assert check_noise_source(plain, owner="Demo", std=0.1) is plain
    close = _Source(0.1 * (1 + 1e-7))
    assert check_noise_source(close, owner="Demo", std=0.1) is close
    assert check_noise_source(close, owner="Demo") is close
    assert check_noise_source(_Source(1), owner="Demo", std=1.0).std == 1
    with pytest.raises(ValueError, match=r"^Demo: the noise_source's adversary has std=0\.100001 but "
                                         r"std=0\.1; the adversary reweights the nominal noise"):
        check_noise_source(_Source(0.1 * (1 + 1e-5)), owner="Demo", std=0.1)
    with pytest.raises(ValueError, match=r"^Demo: noise_source must be callable or None, got int\.$"):
        check_noise_source(3, owner="Demo")


def test_make_kl_ball_edges_and_default_name():
    """``kl_ball`` with ``std`` 0 is refused, named with the default argument name; a ``std`` below 1
    is accepted and reaches the ball with its radius and cells; other distributions have none."""
    from torchrl_tg.envs.noise import make_kl_ball

    assert make_kl_ball(0.1, "gaussian", kl_radius=0.1, num_sigma_points=9, owner="Demo") is None
    ball = make_kl_ball(0.5, "kl_ball", kl_radius=0.2, num_sigma_points=7, owner="Demo")
    assert repr(ball) == "KLBall(kl_radius=0.2, num_sigma_points=7, std=0.5)"
    with pytest.raises(ValueError, match=r"^Demo: distribution='kl_ball' reweights Gaussian noise of std > 0, "
                                         r"got std=0\.$"):
        make_kl_ball(0, "kl_ball", kl_radius=0.1, num_sigma_points=9, owner="Demo")


def test_noise_scales_are_float32_whatever_the_default_dtype():
    """``(std, sqrt(3) std)`` as 0-d float32 tensors, also under a float64 default dtype."""
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        std, half_width = noise_scales(0.1)
    finally:
        torch.set_default_dtype(default)
    assert std.dtype == half_width.dtype == torch.float32 and std.shape == half_width.shape == ()
    assert float(std) == pytest.approx(0.1) and float(half_width) == pytest.approx(0.1 * 3**0.5)


@pytest.mark.parametrize("distribution", ["gaussian", "uniform"])
def test_draw_velocity_noise_rows_are_each_generators_own_draw(distribution):
    """Row ``i`` of ``draw_velocity_noise_rows`` is, bit for bit, ``draw_velocity_noise`` from
    ``generators[i]`` (its own distribution, std and half-width), written in place into ``out``;
    the global generator is not drawn from."""
    from torchrl_tg.envs.noise import draw_velocity_noise_rows

    std, half_width = noise_scales(0.3)
    out = torch.empty(3, 4)
    gens = [torch.Generator().manual_seed(s) for s in (5, 6, 7)]
    global_state = torch.get_rng_state()
    got = draw_velocity_noise_rows(distribution, std, half_width, list(out.unbind(0)), gens, out)
    assert got.data_ptr() == out.data_ptr() and torch.equal(torch.get_rng_state(), global_state)
    for i, seed in enumerate((5, 6, 7)):
        ref = draw_velocity_noise(distribution, std, half_width, (4,), torch.Generator().manual_seed(seed))
        assert torch.equal(out[i], ref), i
    other = "uniform" if distribution == "gaussian" else "gaussian"
    assert not torch.equal(out[0], draw_velocity_noise(other, std, half_width, (4,),
                                                       torch.Generator().manual_seed(5)))


def test_velocity_index_is_int64_or_none_for_the_whole_vector():
    """Indices given as int32 (a NumPy config's) become an int64 index array; all the entries in
    order give ``None`` (the whole vector)."""
    import numpy as np

    from torchrl_tg.envs.noise import velocity_index

    class _Adapter:
        velocity_size = 4

    index = velocity_index(_Adapter(), np.array([0, 2], dtype=np.int32))
    assert index.dtype == np.int64 and index.tolist() == [0, 2]
    assert velocity_index(_Adapter(), range(4)) is None
    assert velocity_index(_Adapter(), [1, 0, 2, 3]).tolist() == [1, 0, 2, 3]


def test_perturb_velocity_adds_in_float64():
    """A simulator that reports float32 velocities: the perturbed vector is written back in float64,
    the float64 sum of the two (all entries, and the indexed ones only)."""
    import numpy as np

    from torchrl_tg.envs.noise import perturb_velocity

    class _Adapter:
        def __init__(self):
            self.velocity = np.array([0.1, 0.2, 0.3], dtype=np.float32)

        def get_velocity(self):
            return self.velocity

        def set_velocity(self, v):
            self.written = v

        def observe(self):
            return self.written

    noise = np.array([1e-3, 2e-3, 3e-3], dtype=np.float32)
    a = _Adapter()
    out = perturb_velocity(a, None, noise)
    assert out.dtype == np.float64
    assert np.array_equal(out, a.velocity.astype(np.float64) + noise.astype(np.float64))
    b = _Adapter()
    out = perturb_velocity(b, np.array([0, 2]), noise[:2])
    ref = b.velocity.astype(np.float64)
    ref[[0, 2]] += noise[:2].astype(np.float64)
    assert out.dtype == np.float64 and np.array_equal(out, ref)
