"""An adversary trained against a fixed CartPole controller lowers its return; large beta keeps it nominal."""

from __future__ import annotations

import math

import pytest
import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule

from torchrl_tg.evaluation.attack import AttackConfig, attack_report, train_adversary
from torchrl_tg.training.factories import make_single_env


class LinearController(torch.nn.Module):
    """A fixed balancing controller: push right iff 0.1 x + 0.5 x' + 10 theta + 2 theta' > 0."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor([0.1, 0.5, 10.0, 2.0]))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return ((obs * self.w).sum(-1) > 0).long()


STD = 0.05  # std of the nominal velocity noise (x_dot, theta_dot)


def _make_env_fn(std):
    cfg = OmegaConf.create({"id": "CartPole-v1", "max_episode_steps": None,
                            "noise": {"distribution": "gaussian", "std": std, "velocity_indices": None}})
    return lambda noise_source=None: make_single_env(cfg, seed=0, noise_source=noise_source)


@pytest.fixture(scope="module")
def policy():
    return TensorDictModule(LinearController(), ["observation"], ["action"])


def test_adversary_lowers_return_of_fixed_policy(policy):
    mk = _make_env_fn(STD)
    # 3 batches of 1000 frames, 3 evaluation episodes each way (the cost is the env steps)
    adversary, history = train_adversary(policy, mk, AttackConfig(std=STD, beta=0.5, frames=3000))
    report = attack_report(policy, mk, adversary, episodes=3, max_steps=500)
    nominal, attacked = report["nominal"]["return_mean"], report["attacked"]["return_mean"]
    assert nominal >= 450, f"the controller should balance under nominal noise, got {nominal}"
    # measured: 500 -> ~55 at this setting (~81 after 5000 frames, ~29 after 2000: the attack is
    # strongest early, at a large KL); require at least a halving
    assert attacked < 0.5 * nominal, report
    assert history[-1]["kl"] > 0.05


def test_cell_sum_attacker_lowers_return_of_fixed_policy(policy):
    """The cell-sum estimator (tests/test_cell_sum.py) as the attacker's gradient, at a KL radius."""
    mk = _make_env_fn(STD)
    with pytest.raises(ValueError, match="estimator='cell_sum' needs collection='adversarial'"):
        train_adversary(policy, mk, AttackConfig(std=STD, estimator="cell_sum", collection="nominal"))
    with pytest.raises(ValueError, match="AttackConfig.estimator must be"):
        train_adversary(policy, mk, AttackConfig(std=STD, estimator="exact"))
    cfg = AttackConfig(std=STD, beta=0.5, kl_target=0.3, frames=3000, estimator="cell_sum")
    adversary, history = train_adversary(policy, mk, cfg)
    report = attack_report(policy, mk, adversary, episodes=3, max_steps=500)
    nominal, attacked = report["nominal"]["return_mean"], report["attacked"]["return_mean"]
    # measured: 500 -> 279-288 at KL 0.27 (the score-function attacker at target 0.03 reaches KL
    # 0.085 and leaves 500; at target 0.3 it overshoots to 0.72 for 164)
    assert attacked < 0.75 * nominal, report
    assert 0.1 < history[-1]["kl"] < 1.0, history[-1]


def test_state_independent_attacker_has_one_kernel_for_every_state(policy):
    mk = _make_env_fn(STD)
    cfg = AttackConfig(std=STD, beta=0.5, kl_target=0.1, frames=2000, state_independent=True)
    adversary, history = train_adversary(policy, mk, cfg)
    from tensordict import TensorDict
    td = TensorDict({"observation": torch.randn(5, 4), "action": torch.randint(0, 2, (5,))}, [5])
    logits = adversary.logits(td)
    assert torch.equal(logits, logits[:1].expand_as(logits))  # the same cells' weights everywhere
    assert history[-1]["kl"] > 1e-4  # and it moved away from the nominal kernel (measured 9e-4)


def test_vector_collector_path_trains_the_same_adversary(policy):
    """``env_cfg`` (one env): the VectorCollector's batches are TorchRL Collector's, so is the attacker."""
    cfg_env = OmegaConf.create({"id": "CartPole-v1", "max_episode_steps": None,
                                "noise": {"distribution": "gaussian", "std": STD, "velocity_indices": None}})
    cfg = AttackConfig(std=STD, beta=0.5, kl_target=0.1, frames=2000, seed=0)  # _make_env_fn seeds with 0
    ref, h_ref = train_adversary(policy, _make_env_fn(STD), cfg)
    fast, h_fast = train_adversary(policy, _make_env_fn(STD), cfg, env_cfg=cfg_env)
    for (k, a), b in zip(ref.state_dict().items(), fast.state_dict().values()):
        assert torch.equal(a, b), k
    assert h_ref == h_fast
    with pytest.raises(ValueError, match="multiple of num_envs=3"):
        train_adversary(policy, _make_env_fn(STD), AttackConfig(std=STD, frames=1000, num_envs=3), env_cfg=cfg_env)


def test_large_beta_stays_nominal(policy):
    mk = _make_env_fn(STD)
    _, history = train_adversary(policy, mk, AttackConfig(std=STD, beta=50.0, frames=2000))  # KL ~0.002
    assert history[-1]["kl"] < 0.01, history[-1]
    assert abs(history[-1]["ratio_mean"] - 1) < 0.05


def test_attack_trains_through_the_losses_loss_adversary(policy, monkeypatch):
    """The attack's adversary objective is TGPPOLoss.loss_adversary (one wiring), with cfg.beta."""
    from torchrl_tg.objectives import TGPPOLoss

    calls = []
    original = TGPPOLoss.loss_adversary

    def spy(self, tensordict):
        calls.append(float(self.beta))
        return original(self, tensordict)

    monkeypatch.setattr(TGPPOLoss, "loss_adversary", spy)
    cfg = AttackConfig(std=STD, beta=0.7, frames=200, frames_per_batch=100, epochs=1, minibatch=50)
    _, history = train_adversary(policy, _make_env_fn(STD), cfg)
    assert len(history) == 2
    assert len(calls) == 4 and all(b == pytest.approx(0.7) for b in calls)


def test_attack_config_rejects_unknown_fields():
    with pytest.raises(TypeError, match="'betta' \\(did you mean 'beta'\\?\\).*Accepted keyword arguments"):
        AttackConfig(betta=0.1)


@pytest.mark.parametrize("collection", ["adversarial", "nominal"])
def test_attack_collects_from_the_adversary_or_the_nominal_kernel(policy, collection):
    """Adversarial collection: the collecting env draws its noise from the attacker (its live noise
    source); nominal: from p, the ratios correct it. The loss is told which."""
    from torchrl_tg.objectives import TGPPOLoss

    sources, modes = [], []
    mk = _make_env_fn(STD)

    def recording_mk(noise_source=None):
        sources.append(noise_source)
        return mk(noise_source=noise_source)

    original = TGPPOLoss.loss_adversary

    def spy(self, tensordict):
        modes.append(self.collection)
        return original(self, tensordict)

    cfg = AttackConfig(std=STD, beta=0.7, frames=100, frames_per_batch=100, epochs=1, minibatch=50,
                       collection=collection)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(TGPPOLoss, "loss_adversary", spy)
        train_adversary(policy, recording_mk, cfg)
    assert callable(sources[-1]) == (collection == "adversarial")
    assert modes and set(modes) == {collection}


def test_attack_names_a_bad_collection(policy):
    with pytest.raises(ValueError, match="collection"):
        train_adversary(policy, _make_env_fn(STD), AttackConfig(std=STD, collection="both"))


# --- attackers as one group, projection onto the radius (issue 25, items 3 and 4) ---------------

def _cartpole_env_cfg(std=STD):
    return OmegaConf.create({"id": "CartPole-v1", "max_episode_steps": None,
                             "noise": {"distribution": "gaussian", "std": std, "velocity_indices": None}})


def _nan_free(history):
    """History rows with NaN (no episode ended in the batch) as None, so that == compares them."""
    return [{k: (None if v != v else v) for k, v in row.items()} for row in history]


def _group_case():
    """Three attackers on two controllers: families and seeds differ, as in the protocol."""
    other = LinearController()
    with torch.no_grad():
        other.w.mul_(torch.tensor([1.0, 0.8, 1.2, 1.0]))
    policies = [TensorDictModule(LinearController(), ["observation"], ["action"]),
                TensorDictModule(other, ["observation"], ["action"])]
    small = dict(std=STD, beta=0.5, kl_target=0.1, frames=200, frames_per_batch=100, epochs=1, minibatch=50)
    cfgs = [AttackConfig(**small, seed=0, state_independent=True), AttackConfig(**small, seed=1),
            AttackConfig(**small, seed=2, gamma=1.0, lmbda=1.0)]
    return [policies[0], policies[0], policies[1]], cfgs


def test_attack_group_equals_its_single_attacks():
    """batch_policy=False: every attacker of the group is its single attack (VectorCollector path),
    bit for bit, parameters and history; batch_policy=True (the stacked adversary call): the same
    histories to float32 rounding. Measured on this case: identical (KL, beta and ratio differ by
    0.0); the bound allowed, 1e-5 relative, is for other BLAS paths (the seed groups' stacked calls
    differ by up to 7.7e-7 of a tensor's scale on a first batch, tests/test_seeds.py)."""
    from torchrl_tg.evaluation.attack import train_attack_group
    from torchrl_tg.training.factories import make_env

    policies, cfgs = _group_case()
    env_cfg = _cartpole_env_cfg()
    singles = []
    for policy, cfg in zip(policies, cfgs):
        def mk(noise_source=None, seed=cfg.seed):
            return make_env(env_cfg, seed=seed, noise_source=noise_source)
        singles.append(train_adversary(policy, mk, cfg, env_cfg=env_cfg))
    advs, hists, _ = train_attack_group(policies, [env_cfg] * 3, cfgs, batch_policy=False)
    for (ref, h_ref), adv, h in zip(singles, advs, hists):
        for (k, a), b in zip(ref.state_dict().items(), adv.state_dict().values()):
            assert torch.equal(a, b), k
        assert _nan_free(h) == _nan_free(h_ref)
    _, stacked, _ = train_attack_group(policies, [env_cfg] * 3, cfgs, batch_policy=True)
    for (_, h_ref), h in zip(singles, stacked):
        for a, b in zip(h_ref, h):
            assert a["frames"] == b["frames"]
            assert a["episode_return"] == pytest.approx(b["episode_return"], nan_ok=True)
            assert a["kl"] == pytest.approx(b["kl"], rel=1e-5, abs=1e-9)
            assert a["beta"] == pytest.approx(b["beta"], rel=1e-5)


def test_attack_group_names_what_its_members_must_share():
    from torchrl_tg.evaluation.attack import train_attack_group

    policies, cfgs = _group_case()
    env_cfg = _cartpole_env_cfg()
    with pytest.raises(ValueError, match=r"cfgs\[1\].frames=300 differs"):
        train_attack_group(policies[:2], [env_cfg] * 2, [cfgs[0], AttackConfig(std=STD, frames=300)])
    with pytest.raises(ValueError, match="collection must be 'adversarial'"):
        train_attack_group(policies[:1], [env_cfg], [AttackConfig(std=STD, collection="nominal")])
    with pytest.raises(ValueError, match="one equal length"):
        train_attack_group(policies, [env_cfg], cfgs)


def _moved_adversary(state_independent: bool):
    from torchrl_tg.modules import make_transition_adversary

    torch.manual_seed(0)
    adv = make_transition_adversary(4, 2, velocity_dim=2, std=STD)
    layers = [m for m in adv.network.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        layers[-1].bias.add_(torch.randn(18))
        if state_independent:
            for m in layers:
                m.weight.zero_()
        else:
            layers[-1].weight.normal_(0, 0.5)
    return adv


@pytest.mark.parametrize("radius", [0.03, 0.1, 3.0])
def test_projection_state_independent_is_the_closed_form(radius):
    """One kernel for every state: after the projection its cell weights' KL (closed form,
    sum_d sum_k w log(w / P_nom) in float64) is the radius for any state, and it lies on the
    segment from the nominal kernel: logits = log P_nom + s (logits_before - log P_nom)."""
    from tensordict import TensorDict

    from torchrl_tg.evaluation.attack import project_to_radius

    adv = _moved_adversary(True)
    td = TensorDict({"observation": torch.randn(1, 4), "action": torch.zeros(1, 2)}, [1])
    before = adv.logits(td).double()
    out = project_to_radius(adv, radius, td)
    other = TensorDict({"observation": torch.randn(7, 4), "action": torch.ones(7, 2)}, [7])
    w = torch.softmax(adv.logits(other).double(), -1)
    p = torch.softmax(adv.nominal_logits.double(), -1)
    kl = (w * (w.log() - p.log())).sum((-1, -2))
    assert torch.allclose(kl, torch.full_like(kl, radius), rtol=2e-5)
    # kl_after is read back from the float32 weights written: measured within 4.5e-6 relative
    assert out["kl_after"] == pytest.approx(radius, rel=2e-5)
    nominal = adv.nominal_logits.double()
    expected = nominal + out["scale"] * (before - nominal)
    assert torch.allclose(adv.logits(td).double(), expected, atol=1e-5)


def test_projection_state_dependent_matches_the_batch_mean():
    from tensordict import TensorDict

    from torchrl_tg.evaluation.attack import batch_kl, project_to_radius, scale_deviation

    adv = _moved_adversary(False)
    g = torch.Generator().manual_seed(1)
    td = TensorDict({"observation": torch.randn(64, 4, generator=g),
                     "action": torch.randn(64, 2, generator=g)}, [64])
    out = project_to_radius(adv, 0.05, td)
    batch = td.clone()
    batch.set(("next", "done"), torch.zeros(64, 1, dtype=torch.bool))
    assert batch_kl(adv, batch) == pytest.approx(0.05, rel=1e-5)  # the adversary's own KL
    assert out["kl_before"] > 0.05 > 0 and 0 < out["scale"] < 1
    scale_deviation(adv, 0.0)  # the nominal kernel
    assert batch_kl(adv, batch) == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="radius must be finite and > 0"):
        project_to_radius(adv, 0.0, td)


def test_train_attackers_projects_every_attacker_onto_its_radius():
    """Agents x families x restarts, one group; every attacker ends on its radius over the batch it
    was projected on; a state-independent one also on a fresh batch (kl_check)."""
    from torchrl_tg.evaluation.attack import train_attackers

    policies, _ = _group_case()
    base = AttackConfig(std=STD, beta=0.5, frames=100, frames_per_batch=100, epochs=1, minibatch=50)
    out = train_attackers([policies[0], policies[2]], [_cartpole_env_cfg()] * 2, [3, 5], radii=[0.05], std=STD,
                          base=base, restarts=2)
    assert [(a.agent, a.family, a.restart, a.seed) for a in out] == [
        (0, "si", 0, 3), (0, "si", 1, 1003), (0, "sd", 0, 3), (0, "sd", 1, 1003),
        (1, "si", 0, 5), (1, "si", 1, 1005), (1, "sd", 0, 5), (1, "sd", 1, 1005)]
    for a in out:
        assert a.kl_projected == pytest.approx(0.05, rel=1e-5), a
        if a.family == "si":
            assert a.kl_check == pytest.approx(0.05, rel=1e-5)
        assert len(a.history) == 1 and a.beta == a.history[-1]["beta"]
    with pytest.raises(ValueError, match="families must be"):
        train_attackers(policies[:1], [_cartpole_env_cfg()], [0], radii=[0.1], std=STD, base=base, families=("x",))


def test_strongest_attack_keeps_every_attacker_and_the_minimum(tmp_path):
    """Two CartPole 'agents' x 2 families x 1 restart: one row per attacker with its KLs, every
    attacker on the condition's episode seeds, the worst case the minimum; a rerun reads the saved
    attackers instead of training (same rows)."""
    from types import SimpleNamespace

    from torchrl_tg.evaluation.aggregate import strongest_of
    from torchrl_tg.evaluation.conditions import episode_seed
    from torchrl_tg.evaluation.strongest_attack import StrongestAttackCondition, strongest_attack

    policies, _ = _group_case()
    env = _cartpole_env_cfg()
    runs = [SimpleNamespace(cfg=OmegaConf.create({"env": env, "eval": {"max_steps": 60}}),
                            models=SimpleNamespace(actor=p), run=f"r{i}", algorithm="A", env="CartPole-v1", seed=i)
            for i, p in enumerate([policies[0], policies[2]])]
    cond = StrongestAttackCondition(0.05, 100)
    base = AttackConfig(beta=0.5, gamma=1.0, lmbda=1.0, frames_per_batch=100, epochs=1, minibatch=50)
    lines = []
    res = strongest_attack(runs, cond, base=base, restarts=1, episodes=3, out=tmp_path, log=lines.append)
    rows = res["attackers"]
    assert [(r["run"], r["family"], r["restart"]) for r in rows] == [
        ("r0", "si", 0), ("r0", "sd", 0), ("r1", "si", 0), ("r1", "sd", 0)]
    assert all(r["kl_projected"] == pytest.approx(0.05, rel=1e-4) for r in rows)
    assert all(r["std"] == STD and r["attacker_seed"] == 12345 + 7 * int(r["run"][1]) + 1 for r in rows)
    seeds = {(e["episode"], e["episode_seed"]) for e in res["episodes"]}
    assert seeds == {(i, episode_seed(12345, "strongest_kl0.05", i)) for i in range(3)}  # shared by all
    worst = strongest_of(rows)["agents"]
    assert [w["worst"] for w in worst] == [min(r["return_mean"] for r in rows if r["run"] == run) for run in ("r0", "r1")]
    again = strongest_attack(runs, cond, base=base, restarts=1, episodes=3, out=tmp_path, log=lines.append)
    assert "read from" in lines[-len(rows) - 1]
    assert again["attackers"] == rows
    assert (tmp_path / "attackers.csv").read_text().count("\n") == 5


def test_a_diverged_attacker_is_listed_not_evaluated_and_not_the_worst_case(tmp_path):
    """An attacker whose training left NaN parameters (walker2d_v4/ppo-U's std-0.1 attack, one of
    its 20) is no kernel inside the ball: strongest_attack lists it with ``diverged = 1`` and no
    return, evaluates the others as before (the same episodes), and the worst case is over them."""
    from types import SimpleNamespace

    from torchrl_tg.evaluation.aggregate import strongest_of
    from torchrl_tg.evaluation.strongest_attack import StrongestAttackCondition, strongest_attack

    policies, _ = _group_case()
    runs = [SimpleNamespace(cfg=OmegaConf.create({"env": _cartpole_env_cfg(), "eval": {"max_steps": 60}}),
                            models=SimpleNamespace(actor=p), run=f"r{i}", algorithm="A", env="CartPole-v1", seed=i)
            for i, p in enumerate([policies[0], policies[2]])]
    cond = StrongestAttackCondition(0.05, 100)
    base = AttackConfig(beta=0.5, gamma=1.0, lmbda=1.0, frames_per_batch=100, epochs=1, minibatch=50)
    clean = strongest_attack(runs, cond, base=base, restarts=1, episodes=3, out=tmp_path, log=lambda _: None)
    assert all(r["diverged"] == 0 for r in clean["attackers"])
    saved = torch.load(tmp_path / "attackers.pt", weights_only=False)
    broken = [a for a in saved["attackers"] if a.family == "sd"]  # the second and the last attacker
    assert len(broken) == 2 and not any(a.diverged for a in broken)
    with torch.no_grad():
        for a in broken:
            next(a.adversary.parameters()).fill_(float("nan"))
    assert all(a.diverged for a in broken)
    torch.save(saved, tmp_path / "attackers.pt")
    lines = []
    res = strongest_attack(runs, cond, base=base, restarts=1, episodes=3, out=tmp_path, log=lines.append)
    rows = res["attackers"]
    assert [(r["run"], r["family"], r["diverged"]) for r in rows] == [
        ("r0", "si", 0), ("r0", "sd", 1), ("r1", "si", 0), ("r1", "sd", 1)]
    assert "return_mean" not in rows[1] and sum(line.endswith("not evaluated") for line in lines) == 2
    assert [rows[0], rows[2]] == [clean["attackers"][0], clean["attackers"][2]]
    assert [e for e in res["episodes"]] == [e for e in clean["episodes"] if e["family"] != "sd"]
    worst = strongest_of(rows)["agents"]
    assert [(w["worst"], w["diverged"], w["attackers"]) for w in worst] == [
        (rows[0]["return_mean"], 1, 1), (rows[2]["return_mean"], 1, 1)]
    text = (tmp_path / "attackers.csv").read_text().splitlines()  # the last attacker's row too
    assert len(text) == 5 and text[0].endswith(",diverged") and text[2].endswith(",1") and text[4].endswith(",1")
    assert ",," in text[2]
    with pytest.raises(ValueError, match="every attacker of r0 .* diverged"):
        strongest_of([rows[1]])


def test_train_attackers_reports_an_attacker_that_diverged_with_several_check_batches(monkeypatch):
    """An attacker whose parameters turn NaN before its check batches (as one of walker2d_v4/ppo-U's
    std-0.1 attackers did in training) gets a NaN ``kl_check`` and SE and ``diverged``; the others'
    numbers are those of the same run without it (with ``check_batches`` > 1 the SE over NaN
    check KLs raised inside ``statistics.stdev``)."""
    from torchrl_tg.evaluation import attack as attack_module

    policies, _ = _group_case()
    base = AttackConfig(std=STD, beta=0.5, frames=100, frames_per_batch=100, epochs=1, minibatch=50)
    args = ([policies[0]], [_cartpole_env_cfg()], [3])
    kw = dict(radii=[0.05], std=STD, base=base, restarts=1, check_batches=3)
    clean = attack_module.train_attackers(*args, **kw)
    real = attack_module.train_attack_group

    def breaking(*a, on_extra, **k):
        def hook(g, adversary, step, batch):
            if g == 1 and step == 1:  # the sd attacker, at its first check batch (one projection batch)
                with torch.no_grad():
                    next(adversary.parameters()).fill_(float("nan"))
            return on_extra(g, adversary, step, batch)
        return real(*a, on_extra=hook, **k)

    monkeypatch.setattr(attack_module, "train_attack_group", breaking)
    si, sd = attack_module.train_attackers(*args, **kw)
    assert sd.diverged and math.isnan(sd.kl_check) and math.isnan(sd.kl_check_se)
    assert not si.diverged and (si.kl_check, si.kl_check_se) == (clean[0].kl_check, clean[0].kl_check_se)
    assert math.isfinite(clean[1].kl_check_se) and not clean[1].diverged


def test_reprojection_moves_a_state_dependent_attacker_back_onto_its_radius_on_its_own_states(monkeypatch):
    """With ``reprojections=R`` a state-dependent attacker that a batch puts more than ``tolerance``
    off its radius is projected again on that batch (and a state-independent one never is); R = 0
    is the single projection, attacker for attacker."""
    from torchrl_tg.evaluation import attack as attack_module

    policies, _ = _group_case()
    base = AttackConfig(std=STD, beta=0.5, frames=100, frames_per_batch=100, epochs=1, minibatch=50)
    args = ([policies[0]], [_cartpole_env_cfg()], [3])
    kw = dict(radii=[0.05], std=STD, base=base, restarts=1)
    calls = []
    real = attack_module.project_to_radius

    def spy(adversary, radius, inputs, **k):
        out = real(adversary, radius, inputs, **k)
        calls.append((adversary, out))
        return out

    monkeypatch.setattr(attack_module, "project_to_radius", spy)
    once = attack_module.train_attackers(*args, **kw)
    assert [a.projections for a in once] == [1, 1] and len(calls) == 2
    calls.clear()
    # tolerance 0: every further batch re-projects the state-dependent attacker (its states move)
    again = attack_module.train_attackers(*args, **kw, reprojections=2, tolerance=0.0)
    si, sd = again
    assert (si.family, si.projections, sd.family, sd.projections) == ("si", 1, "sd", 3)
    assert [c[0] is sd.adversary for c in calls] == [False, True, True, True]
    assert sd.kl_projected == pytest.approx(0.05, rel=1e-5) and si.kl_check == pytest.approx(0.05, rel=1e-5)
    assert sd.scale == pytest.approx(calls[1][1]["scale"] * calls[2][1]["scale"] * calls[3][1]["scale"])
    # the state-independent attacker is the same with or without reprojection (the same batches before)
    before, after = once[0].adversary.state_dict(), si.adversary.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
    with pytest.raises(ValueError, match="reprojections must be"):
        attack_module.train_attackers(*args, **kw, reprojections=-1)


def test_projection_and_check_pool_several_batches_of_the_attackers_own_states(monkeypatch):
    """``projection_batches=P``: each attacker is projected over the live steps of its first P extra
    batches pooled (the projected attacker's KL over their union is the radius, while one batch
    alone is off it for the state-dependent attacker); ``check_batches=C``: ``kl_check`` is the
    mean over the live steps of the C last batches pooled, ``kl_check_se`` the spread of their own
    means over sqrt(C). Recomputed here from the batches the group collected."""
    import statistics

    from torchrl_tg.evaluation import attack as attack_module

    policies, _ = _group_case()
    base = AttackConfig(std=STD, beta=0.5, frames=100, frames_per_batch=100, epochs=1, minibatch=50)
    real = attack_module.train_attack_group
    captured, batches = [], {}

    def group(*args, on_extra=None, extra_batches=0, **kw):
        def spy(g, adversary, k, batch):
            batches.setdefault(g, []).append(batch)
            on_extra(g, adversary, k, batch)

        captured.append(extra_batches)
        return real(*args, extra_batches=extra_batches, on_extra=spy, **kw)

    monkeypatch.setattr(attack_module, "train_attack_group", group)
    out = attack_module.train_attackers([policies[0]], [_cartpole_env_cfg()], [3], radii=[0.05], std=STD,
                                        base=base, restarts=1, projection_batches=3, check_batches=4)
    assert captured == [7]

    def kl(adv, parts):
        return attack_module._mean_kl_at_scales(adv, torch.cat([attack_module._live_inputs(b) for b in parts]))(1.0)

    for g, a in enumerate(out):
        got = batches[g]
        assert len(got) == 7 and a.check_batches == 4 and a.projections == 1
        assert kl(a.adversary, got[:3]) == pytest.approx(0.05, rel=1e-5)  # fitted on the three batches
        assert a.kl_check == pytest.approx(kl(a.adversary, got[3:]), rel=1e-12)
        per = [kl(a.adversary, [b]) for b in got[3:]]
        assert a.kl_check_se == pytest.approx(statistics.stdev(per) / 2, rel=1e-9)
        if a.family == "sd":  # pooling matters: the first batch alone is off the radius
            assert abs(kl(a.adversary, got[:1]) / 0.05 - 1) > 1e-3
            assert a.kl_check_se > 0
        else:  # one kernel for every state: exact, on any batch
            assert a.kl_check_se < 1e-6 * 0.05
    with pytest.raises(ValueError, match="check_batches must be"):
        attack_module.train_attackers([policies[0]], [_cartpole_env_cfg()], [3], radii=[0.05], std=STD,
                                      base=base, check_batches=0)


def test_strongest_attack_group_evaluation_equals_the_per_attacker_loop(tmp_path):
    """``group=True`` (every attacker's episodes in one batch of envs) gives the per-attacker loop's
    episodes bit for bit: the same attackers (the second call reads the first's ``attackers.pt``) of
    two untrained Hopper agents, 3 episodes each (a part of one 10-episode chunk), returns and
    lengths compared with ``==``."""
    import unittest.mock as mock
    from types import SimpleNamespace

    from tests.test_group_evaluation import _actors
    from torchrl_tg.evaluation import group_episodes
    from torchrl_tg.evaluation.strongest_attack import StrongestAttackCondition, strongest_attack
    from torchrl_tg.training.config import compose_config

    cfg = compose_config(["env=hopper", "env.max_episode_steps=40"])
    actors = [m.actor for m in _actors(cfg, 2)]
    runs = [SimpleNamespace(cfg=OmegaConf.create({"env": cfg.env, "eval": {"max_steps": 40}}),
                            models=SimpleNamespace(actor=a), run=f"r{i}", algorithm="A", env="Hopper-v5", seed=i)
            for i, a in enumerate(actors)]
    cond = StrongestAttackCondition(0.05, 100)
    base = AttackConfig(beta=0.5, gamma=1.0, lmbda=1.0, frames_per_batch=100, epochs=1, minibatch=50)
    loop = strongest_attack(runs, cond, base=base, restarts=1, episodes=3, out=tmp_path, group=False,
                            log=lambda _: None)
    calls = []
    real = group_episodes.run_group_episodes
    with mock.patch.object(group_episodes, "run_group_episodes",
                           side_effect=lambda *a, **k: calls.append(len(a[1])) or real(*a, **k)):
        grouped = strongest_attack(runs, cond, base=base, restarts=1, episodes=3, out=tmp_path,
                                   log=lambda _: None)
    assert calls == [4]  # one batch: 2 runs x 2 families
    assert len({e["return"] for e in loop["episodes"]}) == len(loop["episodes"]) == 12  # all differ
    assert grouped["episodes"] == loop["episodes"]
    assert grouped["attackers"] == loop["attackers"]
