"""TG-PPO inside TorchRL's PPOTrainer (torchrl_tg.adapters.torchrl_trainers): right estimator, right players, same update."""

from __future__ import annotations

import copy
import runpy
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import Compose, DoubleToFloat, GymEnv, RewardSum, TransformedEnv
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator
from torchrl.trainers.algorithms import PPOTrainer

from torchrl_tg.adapters.torchrl_trainers import (
    TGValueEstimatorHook,
    TwoPlayerOptimizationStepper,
    make_tg_ppo_trainer,
)
from torchrl_tg.envs import NoisyVelocity
from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives import TGPPOLoss

pytest.importorskip("gymnasium")
ROOT = Path(__file__).resolve().parents[1]
STD = 0.05
BATCH, MINIBATCH, EPOCHS = 128, 32, 2


def _setup(seed: int = 0, beta: float = 0.01):
    torch.manual_seed(seed)
    env = TransformedEnv(
        GymEnv("CartPole-v1", categorical_action_encoding=True),
        Compose(NoisyVelocity(STD, seed=seed), DoubleToFloat(), RewardSum()),
    )
    env.set_seed(seed)
    obs_dim = env.observation_spec["observation"].shape[-1]
    n = int(env.action_spec.space.n)
    actor = ProbabilisticActor(
        TensorDictModule(MLP(in_features=obs_dim, out_features=n, num_cells=[16]), ["observation"], ["logits"]),
        in_keys=["logits"], spec=env.action_spec, distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )
    critic = ValueOperator(MLP(in_features=obs_dim, out_features=1, num_cells=[16]), in_keys=["observation"])
    vel_dim = env.observation_spec["transition_noise"].shape[-1]
    adversary = make_transition_adversary(obs_dim, n, vel_dim, std=STD, hidden_sizes=(16,))
    loss = TGPPOLoss(actor, critic, adversary, beta=beta)
    loss.make_value_estimator(gamma=0.99, lmbda=0.95)
    return env, loss


def _collector(env, loss, batches: int):
    return Collector(env, loss.actor_network, frames_per_batch=BATCH, total_frames=BATCH * batches,
                     auto_register_policy_transforms=False)


# keys the value estimator writes (itself, via the critic, via the adversary)
def _estimator_keys(loss):
    est = loss.value_estimator
    return [*est.out_keys, "state_value", ("next", "state_value"), *loss.adversary_network.out_keys]


class _Recorder:
    """Records the collected batches (after the hook) and every minibatch the trainer trained on."""

    def __init__(self, loss):
        self.loss = loss
        self.batches, self.raw, self.recomputed, self.subs = [], [], [], []

    def batch(self, batch):  # batch_process, registered after TGValueEstimatorHook
        self.batches.append(batch.clone())
        raw = batch.exclude(*_estimator_keys(self.loss)).clone()
        self.raw.append(raw.clone())
        with torch.no_grad():  # by hand, with the networks as they are before this batch's update
            self.recomputed.append(self.loss.value_estimator(raw))
        return batch

    def sub(self, sub_batch):  # process_optim_batch, after the replay buffer's sample
        self.subs.append(sub_batch.clone())
        return sub_batch


def _train(batches: int, **kwargs):
    env, loss = _setup(**{k: kwargs.pop(k) for k in ("seed", "beta") if k in kwargs})
    initial = copy.deepcopy(loss)
    trainer = make_tg_ppo_trainer(collector=_collector(env, loss, batches), loss_module=loss,
                                  num_epochs=EPOCHS, minibatch_size=MINIBATCH, **kwargs)
    rec = _Recorder(loss)
    trainer.register_op("batch_process", rec.batch)
    trainer.register_op("process_optim_batch", rec.sub)
    trainer.train()
    return trainer, loss, initial, rec


def test_trainer_is_torchrl_ppo_trainer_with_two_players():
    env, loss = _setup()
    trainer = make_tg_ppo_trainer(collector=_collector(env, loss, 1), loss_module=loss,
                                  lr=1e-3, adversary_lr=5e-2, agent_clip_norm=0.5, adversary_clip_norm=2.0)
    assert isinstance(trainer, PPOTrainer)
    stepper = trainer.optimization_stepper
    assert isinstance(stepper, TwoPlayerOptimizationStepper)
    assert trainer.optimizer is None
    assert stepper.agent_optimizer.param_groups[0]["lr"] == 1e-3
    assert stepper.adversary_optimizer.param_groups[0]["lr"] == 5e-2
    assert (stepper.agent_clip_norm, stepper.adversary_clip_norm) == (0.5, 2.0)
    agent = {id(p) for g in stepper.agent_optimizer.param_groups for p in g["params"]}
    adversary = {id(p) for g in stepper.adversary_optimizer.param_groups for p in g["params"]}
    assert agent == {id(p) for p in loss.agent_parameters()}
    assert adversary == {id(p) for p in loss.adversary_network.parameters()}
    # TorchRL's own per-epoch GAE is off; the TG hook runs once per collected batch
    assert any(isinstance(m, TGValueEstimatorHook) for m in trainer._modules.values())
    trainer.collector.shutdown()


def test_adversary_kl_grows_from_zero_and_every_frame_is_used_each_epoch():
    trainer, loss, initial, rec = _train(2)
    # at initialisation the adversary is the nominal kernel: ratio 1, KL 0 on the first batch
    first = rec.batches[0]
    assert torch.equal(first["log_transition_ratio"], torch.zeros_like(first["log_transition_ratio"]))
    assert float(first["transition_kl"].abs().max()) == 0.0
    # after training the adversary has moved: positive KL on the second batch, parameters changed
    assert float(rec.batches[1]["transition_kl"].mean()) > 0
    moved = [not torch.equal(a, b) for a, b in zip(loss.adversary_network.parameters(),
                                                    initial.adversary_network.parameters())]
    assert any(moved)
    # each epoch is one pass over the batch without replacement (all frames, once)
    per_batch = EPOCHS * (BATCH // MINIBATCH)
    assert len(rec.subs) == 2 * per_batch
    for b in range(2):
        for e in range(EPOCHS):
            start = b * per_batch + e * (BATCH // MINIBATCH)
            seen = torch.cat([s["index"] for s in rec.subs[start : start + BATCH // MINIBATCH]])
            assert torch.equal(seen.sort().values, torch.arange(BATCH))


def test_advantage_is_ratio_weighted_gae_of_the_batch_with_time():
    _, loss, _, rec = _train(2)
    for batch, by_hand in zip(rec.batches, rec.recomputed):
        assert batch.batch_size == torch.Size([BATCH])  # the hook saw the batch with its time dim
        for key in ("advantage", "value_target", "transition_advantage"):
            torch.testing.assert_close(batch[key], by_hand[key], rtol=0, atol=0)
    # the minibatches carry exactly those advantages (estimated once per batch, not per minibatch)
    per_batch = EPOCHS * (BATCH // MINIBATCH)
    for i, sub in enumerate(rec.subs):
        batch = rec.batches[i // per_batch]
        assert torch.equal(sub["advantage"], batch["advantage"][sub["index"]])
    # ... and on the second batch, where the adversary has moved, that is not plain GAE
    second = rec.raw[1].clone()
    second["log_transition_ratio"] = torch.zeros(BATCH, 1)
    est = loss.value_estimator
    saved = est.adversary_network
    est.__dict__["adversary_network"] = None  # ratios taken from the data: all 1 = plain GAE
    try:
        with torch.no_grad():
            plain = est(second)["advantage"]
    finally:
        est.__dict__["adversary_network"] = saved
    ratios = rec.batches[1]["log_transition_ratio"]
    assert float(ratios.abs().max()) > 0
    assert not torch.allclose(plain, rec.batches[1]["advantage"])


def test_equal_to_the_package_update_on_the_same_minibatches():
    """Same collected batch, same minibatches: PPOTrainer's update = the package's loop, exactly.

    The package's loop (train.py, torchrl_tg.training): estimator once on the batch with time, then
    per minibatch loss(...), one backward, agent grad-norm clip 0.5, agent step, adversary step.
    """
    trainer, loss, initial, rec = _train(1, lr=1e-3, adversary_lr=1e-2)
    ref = initial
    agent_opt = torch.optim.Adam(ref.agent_parameters(), lr=1e-3)
    adversary_opt = torch.optim.Adam(ref.adversary_parameters(), lr=1e-2)
    batch = rec.raw[0].clone()
    with torch.no_grad():
        ref.value_estimator(batch)
    flat = batch.reshape(-1)
    for sub in rec.subs:
        out = ref(flat[sub["index"]])
        agent_opt.zero_grad(set_to_none=True)
        adversary_opt.zero_grad(set_to_none=True)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        torch.nn.utils.clip_grad_norm_(ref.agent_parameters(), 0.5, foreach=True)
        agent_opt.step()
        adversary_opt.step()
    untouched = _setup()[1]  # the same seed: the parameters before training
    for (name, p), q, p0 in zip(loss.named_parameters(), ref.parameters(), untouched.parameters()):
        assert not torch.equal(p, p0), f"{name} did not train"
        torch.testing.assert_close(p, q, rtol=0, atol=0, msg=name)  # bitwise


def test_misuse_is_refused_with_the_fix():
    env, loss = _setup()
    collector = _collector(env, loss, 1)
    with pytest.raises(TypeError, match="add_gae"):
        make_tg_ppo_trainer(collector=collector, loss_module=loss, add_gae=True)
    with pytest.raises(TypeError, match="agent_clip_norm"):
        make_tg_ppo_trainer(collector=collector, loss_module=loss, clip_norm=1.0)
    copied = copy.deepcopy(loss.critic_network)  # an optimiser on a copy of the critic
    opt = torch.optim.Adam([*loss.actor_network.parameters(), *copied.parameters()])
    with pytest.raises(ValueError, match="not in the agent's optimizer"):
        make_tg_ppo_trainer(collector=collector, loss_module=loss, agent_optimizer=opt)
    both = torch.optim.Adam(loss.parameters())
    with pytest.raises(ValueError, match="agent_optimizer holds adversary parameters"):
        TwoPlayerOptimizationStepper(both, None).check_loss(loss)
    with pytest.raises(ValueError, match="share .* parameter"):  # the default adversary Adam overlaps
        make_tg_ppo_trainer(collector=collector, loss_module=loss, agent_optimizer=both)
    # TorchRL's PPOTrainer with its default GAE hook: the TG hook refuses to run a second estimator
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = PPOTrainer(collector=collector, total_frames=BATCH, frame_skip=1, optim_steps_per_batch=1,
                           loss_module=loss, optimizer=torch.optim.Adam(loss.parameters()),
                           gae=loss.value_estimator, progress_bar=False)
    with pytest.raises(ValueError, match="add_gae=False"):
        TGValueEstimatorHook().register(plain)
    collector.shutdown()


def test_example_trains():
    main = runpy.run_path(str(ROOT / "examples" / "torchrl_ppo_trainer.py"))["main"]
    log = main(frames=256, batch=128, beta=0.01)
    assert log["kl"] > 0
    assert 0 < log["ratio_mean"] < 10
