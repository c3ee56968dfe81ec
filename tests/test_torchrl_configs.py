"""torchrl_tg.adapters.torchrl_configs: TG-PPO nodes in TorchRL's Hydra config system, bound to the loss's own modules."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.utils import instantiate

import torchrl_tg.adapters.torchrl_configs as tg_configs
from torchrl_tg.adapters.torchrl_trainers import TGValueEstimatorHook, TwoPlayerOptimizationStepper
from torchrl_tg.objectives import RatioWeightedGAE, TGPPOLoss

pytest.importorskip("gymnasium")
CONFIG_DIR = Path(__file__).resolve().parents[1] / "examples" / "torchrl_config"
TINY = ["frames_per_batch=128", "total_frames=256", "replay_buffer.batch_size=32", "trainer.num_epochs=2",
        "networks.policy_network.num_cells=[16]", "networks.value_network.num_cells=[16]",
        "models.adversary_model.hidden_sizes=[16]", "adversary_optimizer.lr=0.01"]


def _compose(overrides=()):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose("config", overrides=[*TINY, *overrides])


def test_every_node_is_registered_in_torchrl_groups():
    repo = ConfigStore.instance().repo
    for group, name, node in tg_configs.NODES:
        assert f"{name}.yaml" in repo[group], (group, name)
        assert node._target_  # a dataclass with a _target_


def test_loss_node_has_a_field_for_every_constructor_keyword():
    import inspect

    fields = set(tg_configs.TGPPOLossConfig.__dataclass_fields__)
    params = set(inspect.signature(TGPPOLoss.__init__).parameters) - {"self", "kwargs"}
    assert params <= fields, params - fields


def test_composed_yaml_trains_the_loss_own_critic_and_adversary():
    torch.manual_seed(0)
    cfg = _compose()
    trainer = instantiate(cfg.trainer)
    loss = trainer.loss_module
    assert isinstance(loss, TGPPOLoss)
    est = loss.value_estimator
    assert isinstance(est, RatioWeightedGAE)
    # the estimator holds the loss's own modules (no Hydra copies)
    assert est.value_network is loss.critic_network
    assert est.adversary_network is loss.adversary_network
    assert (round(float(est.gamma), 6), round(float(est.lmbda), 6)) == (0.99, 0.95)
    # the adversary is sized from the env: InvertedPendulum (4 obs + 1 action), 2 velocities, std 0.05
    adv = loss.adversary_network
    assert (adv.std, adv.velocity_dim, adv.num_sigma_points) == (0.05, 2, 9)
    assert adv.network[0].in_features == 5
    # the collector acts with the loss's actor; one optimiser per player over the loss's own params
    assert trainer.collector.policy is loss.actor_network
    stepper = trainer.optimization_stepper
    assert isinstance(stepper, TwoPlayerOptimizationStepper)
    agent = [p for g in stepper.agent_optimizer.param_groups for p in g["params"]]
    adversary = [p for g in stepper.adversary_optimizer.param_groups for p in g["params"]]
    assert {id(p) for p in agent} == {id(p) for p in loss.agent_parameters()}
    assert {id(p) for p in adversary} == {id(p) for p in loss.adversary_network.parameters()}
    assert stepper.adversary_optimizer.param_groups[0]["lr"] == 0.01
    assert (stepper.agent_clip_norm, stepper.adversary_clip_norm) == (0.5, None)
    assert any(isinstance(m, TGValueEstimatorHook) for m in trainer._modules.values())

    critic_before = copy.deepcopy(list(loss.critic_network.parameters()))
    adversary_before = copy.deepcopy(list(adv.parameters()))
    kls = []
    trainer.register_op("batch_process", lambda b: kls.append(float(b["transition_kl"].mean())) or b)
    trainer.train()
    assert len(kls) == 2
    assert kls[0] == 0.0 and kls[1] > 0  # nominal at start, moved after one batch
    # the parameters that moved are those of the estimator's critic and adversary
    assert any(not torch.equal(p, q) for p, q in zip(est.value_network.parameters(), critic_before))
    assert any(not torch.equal(p, q) for p, q in zip(est.adversary_network.parameters(), adversary_before))
    assert est.value_network is loss.critic_network and est.adversary_network is loss.adversary_network


def test_misconfigurations_fail_naming_the_field():
    with pytest.raises(Exception, match="trainer.add_gae"):
        instantiate(_compose(["trainer.add_gae=true"]).trainer)
    with pytest.raises(Exception, match="loss.value_estimator.gamma"):
        instantiate(_compose(["trainer.gamma=0.9"]).trainer)
    with pytest.raises(Exception, match="differs from the env's NoisyVelocity std"):
        instantiate(_compose(["models.adversary_model.std=0.1"]).models.adversary_model)
    # the estimator node placed where TorchRL would hand it copies of the networks
    with pytest.raises(TypeError, match="must be bound to the TG loss"):
        tg_configs.make_ratio_weighted_gae()


def test_adversary_node_refuses_an_env_without_noise():
    from torchrl.envs import GymEnv

    with pytest.raises(ValueError, match="no NoisyVelocity transform"):
        tg_configs.make_transition_adversary_from_env(lambda: GymEnv("InvertedPendulum-v5"))


def test_train_py_runs_in_a_process_that_imported_torchrls_config_registry(tmp_path):
    """TorchRL's registry stores ``logger/csv`` (and others) in Hydra's ConfigStore; Hydra 1.3 would
    merge ``conf/logger/csv.yaml`` into that node and fail ("Key 'backend' not in
    'CSVLoggerConfig'"). ``train.py`` hides same-named nodes while it composes, as ``compose_config``
    does. In a fresh interpreter, so the registry's import is this test's own."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = (
        "import runpy, sys\n"
        "import torchrl_tg.adapters.torchrl_configs  # registers TorchRL's config nodes\n"
        f"sys.argv = [{str(root / 'train.py')!r}, 'env=cartpole', 'collector.frames_per_batch=64',\n"
        "            'collector.total_frames=64', 'eval.interval=64', 'eval.episodes=1', 'eval.max_steps=10',\n"
        f"            'logger.progress_bar=false', 'hydra.run.dir={tmp_path / 'run'}']\n"
        f"runpy.run_path({str(root / 'train.py')!r}, run_name='__main__')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "run" / "summary.json").is_file()
