"""An adversary trained against a fixed CartPole controller lowers its return; large beta keeps it nominal."""

from __future__ import annotations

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
