"""Tests of the sigma-point maths and the TransitionAdversary (exact and thesis ratio modes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn

from torchrl_tg.modules import (
    ObservationNormalizer,
    SigmaPointKernel,
    TransitionAdversary,
    make_transition_adversary,
)
from torchrl_tg.modules import sigma_points as sp

STD = 0.01
K = 9
# E_p[rho] per dimension of thesis mode at w = P_nom (documented in TransitionAdversary).
THESIS_INIT_MEAN_RATIO = 1.9947
THESIS_INIT_MEAN_LOG_RATIO = 0.639


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _phi(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def _nominal_logits(k: int = K, std: float = STD) -> torch.Tensor:
    return sp.log_nominal_cell_probs(k, std, dtype=torch.float32)


def _cell_quadrature(k: int, std: float, n: int = 96, span: float = 14.0):
    """Gauss-Legendre nodes/weights per cell (outer cells cut at +-span std), shape [K, n]."""
    lo, hi = sp.cell_edges(k, std)
    lo = lo.clamp(min=-span * std)
    hi = hi.clamp(max=span * std)
    x, w = np.polynomial.legendre.leggauss(n)
    x = torch.as_tensor(x, dtype=torch.float64)
    w = torch.as_tensor(w, dtype=torch.float64)
    mid, half = (hi + lo) / 2, (hi - lo) / 2
    return mid[:, None] + half[:, None] * x, half[:, None] * w  # [K, n], [K, n]


# --------------------------------------------------------------------------------------------
# sigma-point maths
# --------------------------------------------------------------------------------------------
class TestSigmaPoints:
    @pytest.mark.parametrize("k", [3, 5, 9, 21])
    def test_offsets_and_boundaries(self, k):
        pts = sp.sigma_point_offsets(k, 0.3)
        n = torch.arange(k, dtype=torch.float64) - (k - 1) / 2
        torch.testing.assert_close(pts, n * 0.3 * math.sqrt(2 * math.log(2)))
        b = sp.cell_boundaries(k, 0.3)
        torch.testing.assert_close(b, (pts[1:] + pts[:-1]) / 2)

    @pytest.mark.parametrize("k", [3, 9, 31])
    def test_cell_probs(self, k):
        p = sp.nominal_cell_probs(k, STD)
        torch.testing.assert_close(
            p.sum(), torch.tensor(1.0, dtype=torch.float64), atol=1e-14, rtol=0
        )
        edges = [-math.inf] + (sp.cell_boundaries(k, 1.0)).tolist() + [math.inf]
        ref = torch.tensor(
            [_phi(edges[i + 1]) - _phi(edges[i]) for i in range(k)], dtype=torch.float64
        )
        torch.testing.assert_close(p, ref, atol=1e-12, rtol=1e-9)
        torch.testing.assert_close(p, p.flip(0))

    def test_cell_index_is_nearest_sigma_point(self):
        xi = STD * 6 * torch.randn(10_000, dtype=torch.float64)
        pts = sp.sigma_point_offsets(K, STD)
        nearest = (xi[:, None] - pts).abs().argmin(-1)
        assert torch.equal(sp.cell_index(xi, K, STD), nearest)
        # float32 input, multidimensional
        assert sp.cell_index(xi.float().view(100, 100), K, STD).shape == (100, 100)

    def test_interval_mass_tails(self):
        # ordinary range: direct difference
        a = torch.tensor([-1.0, -0.3, 0.2, 2.0], dtype=torch.float64)
        b = torch.tensor([0.5, 0.1, 1.0, 2.5], dtype=torch.float64)
        ref = torch.log(torch.special.ndtr(b) - torch.special.ndtr(a))
        torch.testing.assert_close(sp.log_standard_normal_interval_mass(a, b), ref)
        # far upper tail: mass of [30, inf) = Phi(-30), both sides
        out = sp.log_standard_normal_interval_mass(
            torch.tensor([30.0, -math.inf]), torch.tensor([math.inf, -30.0])
        )
        ref = torch.special.log_ndtr(torch.tensor(-30.0, dtype=torch.float64))
        torch.testing.assert_close(out, ref.expand(2))
        assert torch.isfinite(
            sp.log_standard_normal_interval_mass(torch.tensor(60.0), torch.tensor(61.0))
        )

    @pytest.mark.parametrize("k", [9, 101])
    def test_truncated_sampling_inside_cells_and_tails(self, k):
        cells = torch.arange(k).repeat_interleave(200)
        x = sp.sample_truncated_normal_in_cell(
            cells, k, STD, generator=_gen(1), dtype=torch.float64
        )
        assert torch.isfinite(x).all()
        assert torch.equal(sp.cell_index(x, k, STD), cells)

    @pytest.mark.parametrize("cell", [0, 2, 4, 7, 8])
    def test_truncated_sampling_conditional_mean(self, cell):
        n = 40_000
        x = sp.sample_truncated_normal_in_cell(
            torch.full((n,), cell), K, 1.0, generator=_gen(2), dtype=torch.float64
        )
        lo, hi = (e[cell].item() for e in sp.cell_edges(K, 1.0))
        pdf = lambda t: 0.0 if math.isinf(t) else math.exp(-t * t / 2) / math.sqrt(2 * math.pi)  # noqa: E731
        mass = _phi(hi) - _phi(lo)
        mean = (pdf(lo) - pdf(hi)) / mass
        tol = 5 * x.std().item() / math.sqrt(n)
        assert abs(x.mean().item() - mean) < tol

    def test_thesis_nominal_prob(self):
        xi = torch.tensor([0.0, 0.013, -0.04])
        eps = STD * math.sqrt(2 * math.log(2)) / 4
        ref = torch.tensor(
            [_phi((v + eps) / STD) - _phi((v - eps) / STD) for v in xi.tolist()],
            dtype=torch.float64,
        )
        torch.testing.assert_close(
            sp.thesis_log_nominal_prob(xi, STD).exp(), ref, rtol=1e-6, atol=0
        )

    @pytest.mark.parametrize(
        "k, std, match",
        [
            (8, 0.1, "num_sigma_points"),
            (1, 0.1, "num_sigma_points"),
            (9.0, 0.1, "num_sigma_points"),
            (9, 0.0, "std"),
            (9, -1.0, "std"),
            (9, math.nan, "std"),
            (9, math.inf, "std"),
        ],
    )
    def test_bad_args(self, k, std, match):
        with pytest.raises(ValueError, match=match):
            sp.validate_sigma_point_args(k, std)


# --------------------------------------------------------------------------------------------
# the kernel: exact mode
# --------------------------------------------------------------------------------------------
class TestExactKernel:
    def _kernel(self, batch=(5, 2), seed=0, mode="exact", scale=1.5):
        logits = scale * torch.randn(*batch, K, generator=_gen(seed))
        return SigmaPointKernel(logits, _nominal_logits(), std=STD, ratio_mode=mode)

    def test_density_integrates_to_one(self):
        kernel = self._kernel(batch=(3, 2))
        nodes, weights = _cell_quadrature(K, STD)  # [K, n]
        flat = nodes.reshape(-1)
        values = flat.view(-1, 1, 1).expand(-1, 3, 2)  # sample dim first
        dens = kernel.log_prob(values).double().exp()  # [K*n, 3, 2]
        total = (dens * weights.reshape(-1, 1, 1)).sum(0)
        torch.testing.assert_close(total, torch.ones(3, 2, dtype=torch.float64), atol=2e-6, rtol=0)
        # the nominal density too
        nom = kernel.nominal_log_prob(flat).double().exp()
        torch.testing.assert_close(
            (nom * weights.reshape(-1)).sum(), torch.tensor(1.0, dtype=torch.float64)
        )

    def test_expected_ratio_is_one(self):
        # E_p[rho] = sum_k P_k * w_k / P_k = 1, by Monte Carlo under the nominal noise
        kernel = self._kernel(batch=(2,), scale=1.0)
        n = 200_000
        xi = STD * torch.randn(n, 2, generator=_gen(3), dtype=torch.float64)
        rho = kernel.log_ratio(xi).double().exp()
        mean, sem = rho.mean(0), rho.std(0) / math.sqrt(n)
        assert ((mean - 1).abs() < 5 * sem).all(), (mean, sem)
        # and by quadrature (exact up to the rounding of the stored nominal logits)
        nodes, weights = _cell_quadrature(K, STD)
        flat = nodes.reshape(-1, 1).expand(-1, 2)
        dens = sp.gaussian_log_density(flat, STD).exp()
        val = (dens * kernel.log_ratio(flat).double().exp() * weights.reshape(-1, 1)).sum(0)
        torch.testing.assert_close(val, torch.ones(2, dtype=torch.float64), atol=2e-6, rtol=0)

    def test_sample_cell_frequencies_and_support(self):
        kernel = self._kernel(batch=(2,), scale=1.0)
        n = 50_000
        xi = kernel.sample((n,), generator=_gen(4))
        assert xi.shape == (n, 2) and xi.dtype == torch.float32 and torch.isfinite(xi).all()
        cells = sp.cell_index(xi, K, STD)
        w = kernel.log_weights.exp()  # [2, K]
        for d in range(2):
            counts = torch.bincount(cells[:, d], minlength=K).double()
            expected = n * w[d]
            keep = expected > 5
            chi2 = ((counts[keep] - expected[keep]) ** 2 / expected[keep]).sum().item()
            dof = int(keep.sum()) - 1
            # chi-square 99.9% quantile is below dof + 4.5 sqrt(2 dof) + 5 for these dof
            assert chi2 < dof + 4.5 * math.sqrt(2 * dof) + 5, chi2
            assert counts[~keep].sum() < 60

    def test_kl_closed_form_vs_monte_carlo(self):
        kernel = self._kernel(batch=(2,), scale=1.0)
        n = 100_000
        xi = kernel.sample((n,), generator=_gen(5))
        log_r = (kernel.log_prob(xi) - kernel.nominal_log_prob(xi)).double()
        mc, sem = log_r.mean(0), log_r.std(0) / math.sqrt(n)
        kl = kernel.kl_to_nominal().double()
        assert ((mc - kl).abs() < 5 * sem + 1e-4).all(), (mc, kl, sem)
        # also equal to torch's categorical KL
        ref = torch.distributions.kl_divergence(
            torch.distributions.Categorical(logits=kernel.logits.double()),
            torch.distributions.Categorical(probs=sp.nominal_cell_probs(K, STD)),
        )
        torch.testing.assert_close(kl, ref, atol=1e-6, rtol=1e-5)

    def test_kl_gradient(self):
        logits = torch.randn(4, 3, K, dtype=torch.float64, requires_grad=True)
        nominal = sp.log_nominal_cell_probs(K, STD)
        kernel = SigmaPointKernel(logits, nominal, std=STD)
        (g,) = torch.autograd.grad(kernel.kl_to_nominal().sum(), logits)
        # autograd of an independent closed form
        logits2 = logits.detach().clone().requires_grad_(True)
        ref = torch.distributions.kl_divergence(
            torch.distributions.Categorical(logits=logits2),
            torch.distributions.Categorical(probs=nominal.exp()),
        )
        (g_ref,) = torch.autograd.grad(ref.sum(), logits2)
        torch.testing.assert_close(g, g_ref)
        # analytic: dKL/dl_j = w_j (r_j - KL)
        w = logits.detach().softmax(-1)
        r = logits.detach().log_softmax(-1) - nominal
        kl = (w * r).sum(-1, keepdim=True)
        torch.testing.assert_close(g, w * (r - kl))

    @pytest.mark.parametrize("mode", ["exact", "thesis"])
    def test_log_prob_gradcheck(self, mode):
        nominal = sp.log_nominal_cell_probs(K, STD)
        xi = STD * torch.randn(3, 2, dtype=torch.float64) * 2

        def f(logits):
            kern = SigmaPointKernel(logits, nominal, std=STD, ratio_mode=mode)
            return kern.log_prob(xi), kern.log_ratio(xi), kern.kl_to_nominal()

        logits = torch.randn(3, 2, K, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(f, (logits,))

    def test_rejects_bad_shapes(self):
        with pytest.raises(ValueError, match="nominal_logits"):
            SigmaPointKernel(torch.zeros(2, K), torch.zeros(K - 2), std=STD)
        with pytest.raises(ValueError, match="num_sigma_points"):
            SigmaPointKernel(torch.zeros(2, 8), torch.zeros(8), std=STD)


# --------------------------------------------------------------------------------------------
# the kernel: thesis mode
# --------------------------------------------------------------------------------------------
class TestThesisKernel:
    def test_values(self):
        logits = torch.randn(4, 2, K, generator=_gen(6))
        kern = SigmaPointKernel(logits, _nominal_logits(), std=STD, ratio_mode="thesis")
        xi = STD * torch.randn(4, 2, generator=_gen(7))
        cells = sp.cell_index(xi, K, STD)
        log_w = logits.log_softmax(-1).gather(-1, cells.unsqueeze(-1)).squeeze(-1)
        torch.testing.assert_close(kern.log_prob(xi), log_w)
        torch.testing.assert_close(
            kern.nominal_log_prob(xi), sp.thesis_log_nominal_prob(xi, STD).float()
        )
        torch.testing.assert_close(
            kern.log_ratio(xi), kern.log_prob(xi) - kern.nominal_log_prob(xi)
        )
        # samples are sigma points, cells distributed as w
        samples = kern.sample((3,), generator=_gen(8))
        pts = sp.sigma_point_offsets(K, STD, dtype=torch.float32)
        assert torch.isclose(samples.unsqueeze(-1), pts).any(-1).all()

    def test_bias_at_nominal_init(self):
        """The documented thesis-mode bias: E_p[rho] ~ 1.9947 per dimension at w = P_nom."""
        kern = SigmaPointKernel(
            _nominal_logits().double().expand(1, K),
            sp.log_nominal_cell_probs(K, STD),
            std=STD,
            ratio_mode="thesis",
        )
        nodes, weights = _cell_quadrature(K, STD, n=200, span=12.0)
        flat = nodes.reshape(-1, 1)
        dens = sp.gaussian_log_density(flat, STD).exp()
        log_rho = kern.log_ratio(flat).double()
        mean_rho = (dens * log_rho.exp() * weights.reshape(-1, 1)).sum().item()
        mean_log_rho = (dens * log_rho * weights.reshape(-1, 1)).sum().item()
        assert abs(mean_rho - THESIS_INIT_MEAN_RATIO) < 1e-4, mean_rho
        assert abs(mean_log_rho - THESIS_INIT_MEAN_LOG_RATIO) < 1e-3, mean_log_rho
        # Monte Carlo agrees (tolerance from the sample count)
        n = 200_000
        xi = STD * torch.randn(n, 1, generator=_gen(9), dtype=torch.float64)
        rho = kern.log_ratio(xi).double().exp()
        assert abs(rho.mean().item() - mean_rho) < 5 * rho.std().item() / math.sqrt(n)
        # std-invariant
        kern2 = SigmaPointKernel(kern.logits, kern.nominal_logits, std=0.3, ratio_mode="thesis")
        torch.testing.assert_close(kern2.log_ratio(flat * 30).double(), log_rho)


# --------------------------------------------------------------------------------------------
# the module
# --------------------------------------------------------------------------------------------
OBS, ACT, VEL = 5, 2, 3
ALL_KEYS = [
    "transition_logits",
    "transition_log_prob",
    "nominal_transition_log_prob",
    "log_transition_ratio",
    "log_transition_ratio_per_dim",
    "transition_kl",
]


def _td(batch, *, noise=True, seed=0, obs_dim=OBS, act_dim=ACT, vel=VEL, std=STD):
    g = _gen(seed)
    td = TensorDict(
        observation=torch.randn(*batch, obs_dim, generator=g),
        action=torch.randn(*batch, act_dim, generator=g),
        batch_size=batch,
    )
    if noise:
        td["next", "transition_noise"] = std * 1.5 * torch.randn(*batch, vel, generator=g)
    return td


def _perturb(adv: TransitionAdversary, seed: int = 0, scale: float = 1.0) -> TransitionAdversary:
    g = _gen(seed)
    with torch.no_grad():
        for p in adv.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))
    return adv


class TestTransitionAdversary:
    @pytest.mark.parametrize("batch", [(), (3,), (2, 4)])
    def test_keys_shapes_and_nominal_init(self, batch):
        adv = make_transition_adversary(OBS, ACT, VEL, std=STD)
        td = adv(_td(batch))
        for key in ALL_KEYS:
            assert key in td.keys()
        assert td["transition_logits"].shape == (*batch, VEL, K)
        for key in [
            "transition_log_prob",
            "nominal_transition_log_prob",
            "log_transition_ratio",
            "transition_kl",
        ]:
            assert td[key].shape == (*batch, 1), key
        assert td["log_transition_ratio_per_dim"].shape == (*batch, VEL)
        # exactly the nominal kernel at init
        assert (td["log_transition_ratio_per_dim"] == 0).all()
        assert (td["log_transition_ratio"].exp() == 1).all()
        assert (td["transition_kl"] == 0).all()
        assert torch.equal(td["transition_log_prob"], td["nominal_transition_log_prob"])
        ref = (
            sp.gaussian_log_density(td["next", "transition_noise"], STD)
            .sum(-1, keepdim=True)
            .float()
        )
        torch.testing.assert_close(td["nominal_transition_log_prob"], ref)

    @pytest.mark.parametrize("batch", [(), (3,), (2, 4)])
    @pytest.mark.parametrize("mode", ["exact", "thesis"])
    def test_consistency_with_kernel(self, batch, mode):
        adv = _perturb(
            make_transition_adversary(OBS, ACT, VEL, std=STD, ratio_mode=mode, hidden_sizes=(8,))
        )
        td = adv(_td(batch, seed=1))
        xi = td["next", "transition_noise"]
        kern = adv.dist_from_logits(td["transition_logits"])
        torch.testing.assert_close(td["log_transition_ratio_per_dim"], kern.log_ratio(xi))
        torch.testing.assert_close(
            td["log_transition_ratio"], kern.log_ratio(xi).sum(-1, keepdim=True)
        )
        torch.testing.assert_close(
            td["log_transition_ratio"],
            td["transition_log_prob"] - td["nominal_transition_log_prob"],
        )
        torch.testing.assert_close(td["transition_kl"], kern.kl_to_nominal().sum(-1, keepdim=True))
        assert (td["transition_kl"] > 0).all()

    def test_no_noise_writes_logits_and_kl_only(self):
        adv = make_transition_adversary(OBS, ACT, VEL, std=STD)
        td = adv(_td((4,), noise=False))
        assert "transition_logits" in td.keys() and "transition_kl" in td.keys()
        assert "transition_log_prob" not in td.keys() and "log_transition_ratio" not in td.keys()

    def test_gradients(self):
        adv = _perturb(make_transition_adversary(OBS, ACT, VEL, std=STD, hidden_sizes=(8,)))
        td = adv(_td((6,)))
        assert td["transition_log_prob"].requires_grad and td["transition_kl"].requires_grad
        assert not td["nominal_transition_log_prob"].requires_grad
        (td["transition_log_prob"].sum() + td["transition_kl"].sum()).backward()
        assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in adv.parameters())

    def test_log_prob_parameter_gradient_finite_differences(self):
        adv = _perturb(
            make_transition_adversary(OBS, ACT, VEL, std=STD, hidden_sizes=(4,)), scale=0.5
        )
        adv = adv.double()
        td = _td((5,)).double()

        def value():
            return adv(td.clone())["transition_log_prob"].sum()

        bias = adv.network[-1].bias
        (g,) = torch.autograd.grad(value(), bias)
        h = 1e-6
        fd = torch.empty_like(bias)
        with torch.no_grad():
            for i in range(bias.numel()):
                bias[i] += h
                up = value()
                bias[i] -= 2 * h
                down = value()
                bias[i] += h
                fd[i] = (up - down) / (2 * h)
        torch.testing.assert_close(g, fd, atol=1e-6, rtol=1e-5)

    @pytest.mark.parametrize("batch", [(), (3,), (2, 4)])
    def test_sample_noise_and_noise_source(self, batch):
        adv = _perturb(make_transition_adversary(OBS, ACT, VEL, std=STD, hidden_sizes=(8,)))
        td = _td(batch, noise=False)
        fn = adv.noise_source(_gen(11))
        xi = fn(td)
        assert xi.shape == (*batch, VEL) and xi.dtype == torch.float32 and not xi.requires_grad
        xi2 = adv.noise_source(_gen(11))(td)
        assert torch.equal(xi, xi2)
        assert torch.equal(adv.sample_noise(td, generator=_gen(11)), xi)
        assert set(td.keys()) == {"observation", "action"}  # the source writes nothing

    def test_noise_source_follows_updates_and_concentrates(self):
        adv = make_transition_adversary(OBS, ACT, 1, std=STD, hidden_sizes=(8,))
        fn = adv.noise_source(_gen(12))
        with torch.no_grad():
            adv.network[-1].bias.zero_()
            adv.network[-1].bias[K - 1] = 30.0  # all mass on the outer-right cell
        xi = fn(_td((100,), noise=False, vel=1))
        assert (sp.cell_index(xi, K, STD) == K - 1).all()

    @pytest.mark.parametrize("mode", ["exact", "thesis"])
    def test_discrete_actions(self, mode):
        n_act = 3
        adv = _perturb(
            make_transition_adversary(4, n_act, 2, std=0.05, ratio_mode=mode, hidden_sizes=(8,))
        )
        idx = torch.tensor([0, 2, 1, 2])
        base = _td((4,), obs_dim=4, act_dim=n_act, vel=2, std=0.05)
        outs = []
        for action in [
            idx,
            idx.unsqueeze(-1),
            nn.functional.one_hot(idx, n_act).float(),
            nn.functional.one_hot(idx, n_act).bool(),
            nn.functional.one_hot(idx, n_act),
        ]:
            td = base.clone()
            td["action"] = action
            outs.append(adv(td)["log_transition_ratio"])
        for out in outs[1:]:
            torch.testing.assert_close(out, outs[0])
        with pytest.raises(ValueError, match="num_actions"):
            adv.num_actions = None
            td = base.clone()
            td["action"] = idx
            adv(td)

    def test_normalizer_applied(self):
        norm = ObservationNormalizer(OBS)
        norm.update(torch.randn(50, OBS) * 3 + 1)
        adv = _perturb(
            make_transition_adversary(OBS, ACT, VEL, std=STD, hidden_sizes=(8,), normalizer=norm)
        )
        td = _td((4,))
        logits = adv(td.clone())["transition_logits"]
        ref = adv.network(torch.cat([norm.normalize(td["observation"]), td["action"]], -1)).view(
            4, VEL, K
        )
        torch.testing.assert_close(logits, ref)
        assert "normalizer.rms.mean" in adv.state_dict() and "nominal_logits" in adv.state_dict()
        assert torch.equal(td["observation"], _td((4,))["observation"])  # raw key untouched

    def test_tensordict_module_api(self):
        adv = make_transition_adversary(OBS, ACT, VEL, std=STD)
        assert adv.in_keys == ["observation", "action", ("next", "transition_noise")]
        assert set(adv.out_keys) == set(ALL_KEYS)
        assert adv.log_prob_key == "transition_log_prob"
        seq = TensorDictSequential(adv)
        out = seq(_td((2,)))
        assert (out["log_transition_ratio"] == 0).all()
        # custom keys
        custom = TransitionAdversary(
            adv.network, std=STD, velocity_dim=VEL, in_keys=("obs", "act"), noise_key="xi"
        )
        td = TensorDict(
            obs=torch.randn(2, OBS), act=torch.randn(2, ACT), xi=torch.zeros(2, VEL), batch_size=[2]
        )
        assert custom(td)["log_transition_ratio_per_dim"].shape == (2, VEL)

    def test_network_output_checked(self):
        adv = TransitionAdversary(nn.Linear(OBS + ACT, 7), std=STD, velocity_dim=VEL)
        with pytest.raises(ValueError, match="velocity_dim \\* num_sigma_points"):
            adv(_td((2,)))
        adv = make_transition_adversary(OBS, ACT, VEL, std=STD)
        td = _td((2,))
        td["next", "transition_noise"] = torch.zeros(2, VEL + 1)
        with pytest.raises(ValueError, match="velocity_dim"):
            adv(td)

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            (dict(num_sigma_points=8), "num_sigma_points"),
            (dict(num_sigma_points=1), "num_sigma_points"),
            (dict(std=0.0), "std"),
            (dict(std=-0.1), "std"),
            (dict(std=math.nan), "std"),
            (dict(std=math.inf), "std"),
            (dict(velocity_dim=0), "velocity_dim"),
            (dict(ratio_mode="approx"), "ratio_mode"),
        ],
    )
    def test_bad_arguments(self, kwargs, match):
        args = dict(std=STD, velocity_dim=VEL) | kwargs
        with pytest.raises(ValueError, match=match):
            TransitionAdversary(nn.Identity(), **args)
        fargs = dict(std=STD) | {k: v for k, v in kwargs.items() if k != "velocity_dim"}
        with pytest.raises(ValueError, match=match):
            make_transition_adversary(OBS, ACT, kwargs.get("velocity_dim", VEL), **fargs)

    def test_factory_validates_before_building(self, monkeypatch):
        built = []
        monkeypatch.setattr(nn.Linear, "__init__", lambda *a, **k: built.append(1))
        with pytest.raises(ValueError, match="std"):
            make_transition_adversary(OBS, ACT, VEL, std=-1.0)
        with pytest.raises(ValueError, match="observation_dim"):
            make_transition_adversary(0, ACT, VEL, std=STD)
        assert not built


class TestKeysAndCellHelpers:
    def test_out_keys_and_set_keys(self):
        adv = make_transition_adversary(OBS, ACT, VEL, std=STD)
        assert adv.tensor_keys.log_ratio == "log_transition_ratio" and adv.noise_key == (
            "next", "transition_noise")
        custom = TransitionAdversary(
            adv.network, std=STD, velocity_dim=VEL,
            out_keys=["lg", ("a", "lp"), "nlp", "lr", "lrd", "kl"],
        )
        out = custom(_td((4,)))
        for key in ("lg", ("a", "lp"), "nlp", "lr", "lrd", "kl"):
            assert out.get(key, None) is not None, key
        assert not set(ALL_KEYS) & set(out.keys(include_nested=True))
        ref = adv(_td((4,)))
        torch.testing.assert_close(out["lr"], ref["log_transition_ratio"])
        adv.set_keys(kl=("stats", "kl"), noise="xi", observation="obs")
        assert adv.in_keys == ["obs", "action", "xi"] and ("stats", "kl") in adv.out_keys
        td = _td((3,))
        td = TensorDict(obs=td["observation"], action=td["action"], xi=td["next", "transition_noise"],
                        batch_size=[3])
        out = adv(td)
        assert "log_transition_ratio" in out.keys() and ("stats", "kl") in out.keys(include_nested=True)
        with pytest.raises(ValueError, match="not an accepted.*log_ratio"):
            adv.set_keys(log_ration="x")
        with pytest.raises(ValueError, match="NestedKey"):
            adv.set_keys(kl=3)
        with pytest.raises(ValueError, match="out_keys must name 6"):
            TransitionAdversary(adv.network, std=STD, velocity_dim=VEL, out_keys=["a", "b"])

    def test_unknown_keyword_arguments(self):
        with pytest.raises(TypeError, match="'stdd' \\(did you mean 'std'\\?\\).*Accepted.*velocity_dim"):
            TransitionAdversary(nn.Identity(), stdd=STD, velocity_dim=VEL)
        with pytest.raises(TypeError, match="make_transition_adversary\\(\\).*'hidden_size'"):
            make_transition_adversary(OBS, ACT, VEL, std=STD, hidden_size=(8,))

    @pytest.mark.parametrize("ratio_mode", ["exact", "thesis"])
    def test_cell_helpers_equal_forward(self, ratio_mode):
        adv = _perturb(make_transition_adversary(OBS, ACT, VEL, std=STD, ratio_mode=ratio_mode))
        td = _td((6,))
        ref = adv(td.clone())
        x = adv.network_input(td)
        logits = adv.logits_from_input(x)
        torch.testing.assert_close(logits, ref["transition_logits"])
        cells, offset = adv.cell_decomposition(logits, td["next", "transition_noise"])
        assert cells.dtype == torch.int64 and cells.shape == offset.shape == (6, VEL)
        torch.testing.assert_close(
            cells, sp.cell_index(td["next", "transition_noise"], K, STD)
        )
        log_w = adv.cell_log_probs(logits)
        log_ratio = adv.log_ratio_from_cell_log_probs(log_w, cells, offset)
        torch.testing.assert_close(log_ratio, ref["log_transition_ratio"], rtol=1e-5, atol=1e-5)
        kl = adv.kl_from_cell_log_probs(log_w)
        torch.testing.assert_close(kl, ref["transition_kl"], rtol=1e-5, atol=1e-6)
        assert float(kl.detach().min()) > 0
        # the offset does not depend on theta: under new logits the same decomposition holds
        _perturb(adv, seed=1)
        new = adv(td.clone())
        log_w = adv.cell_log_probs(adv.logits_from_input(x))
        torch.testing.assert_close(
            adv.log_ratio_from_cell_log_probs(log_w, cells, offset), new["log_transition_ratio"],
            rtol=1e-5, atol=1e-5,
        )
        # gradients flow through the cell log-probs, not through the offset
        assert not offset.requires_grad and log_w.requires_grad
