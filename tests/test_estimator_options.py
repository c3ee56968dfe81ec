"""The adversary's estimator options: per-epoch refresh of the estimates and strict alternation."""

from __future__ import annotations

import copy
import tempfile

import pytest
import torch

from torchrl_tg.objectives.functional import ratio_weighted_gae_terms
from torchrl_tg.training.build import from_config
from torchrl_tg.training.config import compose_config, validate_config
from torchrl_tg.training.trainer import Trainer

TINY = ["collector.frames_per_batch=128", "collector.total_frames=256", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
        "logger=none", "logger.progress_bar=false"]


def _trainer(overrides=()):
    torch.manual_seed(0)
    # a fixed beta (these tests replay update() from a saved state, which the loss's beta is not part
    # of) and nominal collection (the ratio-weighted estimates they recompute by hand)
    cfg = compose_config(["env=cartpole", "algo=tg_ppo", *TINY, "adversary.kl_target=null", "adversary.clip_epsilon=null",
                          "adversary.collection=nominal", *overrides])
    validate_config(cfg)
    trainer, models = from_config(cfg, tempfile.mkdtemp())
    trainer.observation_normalizer = None  # keep the statistics fixed across update calls
    return trainer, models


def _batch(trainer):
    batch = trainer.collect()
    trainer.prepare(batch)
    return batch


def _state(trainer, models):
    return copy.deepcopy(models.state_dict()), copy.deepcopy({k: o.state_dict() for k, o in trainer.optimizers.items()})


def _restore(trainer, models, state):
    models.load_state_dict(state[0])
    for k, o in trainer.optimizers.items():
        o.load_state_dict(state[1][k])


def _params(models):
    return torch.cat([p.detach().reshape(-1) for p in
                      [*models.actor.parameters(), *models.critic.parameters(), *models.adversary.parameters()]])


def _by_hand(batch, models, loss):
    """The estimates recomputed from their definition: the current adversary's log-ratios, the current
    critic's values, ratio-weighted GAE (functional form); the collected value is kept as PPO's anchor."""
    with torch.no_grad():
        out = models.adversary(batch.select(*models.adversary.in_keys, strict=False))
        log_ratio = out["log_transition_ratio"]
        v = models.critic(batch.select("observation")).get("state_value")
        nv = models.critic(batch.get("next").select("observation")).get("state_value")
        done, term = batch["next", "done"], batch["next", "terminated"]
        est = loss.value_estimator
        terms = ratio_weighted_gae_terms(
            float(est.gamma), float(est.lmbda), v, nv, batch["next", "reward"], done, term,
            log_ratio.masked_fill(done, 0.0), ratio_clip=est.ratio_clip, state_correction=est.state_correction,
            state_ratio_clip=est.state_ratio_clip)
    return out, terms


@pytest.mark.parametrize("fused", ["true", "false"])
def test_per_epoch_refresh_equals_a_recomputation_by_hand(fused):
    trainer, models = _trainer([f"algo.fused_update={fused}"])
    try:
        batch = _batch(trainer)
        start = _state(trainer, models)
        # A: two epochs, the estimates refreshed before the second
        trainer.refresh_estimates_every = "epoch"
        torch.manual_seed(1)
        trainer.update(batch.clone())
        after_a = _params(models)
        # B: one epoch, the estimates recomputed by hand, one more epoch
        _restore(trainer, models, start)
        trainer.refresh_estimates_every, trainer.num_epochs = "batch", 1
        b = batch.clone()
        anchor = b["state_value"].clone()
        torch.manual_seed(1)
        trainer.update(b)
        out, terms = _by_hand(b, models, trainer.loss)
        for k in models.adversary.out_keys:
            b.set(k, out.get(k))
        b.set("advantage", terms.advantage)
        b.set("value_target", terms.value_target)
        b.set("transition_advantage", terms.transition_advantage.masked_fill(b["next", "done"], 0.0))
        b.set("state_weight", terms.state_weight)
        b.set("log_cumulative_transition_ratio", terms.log_cumulative_ratio)
        b.set("state_value", anchor)
        trainer.update(b)
        after_b = _params(models)
        assert not torch.equal(after_a, _params_of(start, models))
        assert torch.equal(after_a, after_b)  # bitwise: the refresh is exactly this recomputation
    finally:
        trainer.close()


def _params_of(state, models):
    m = copy.deepcopy(models)
    m.load_state_dict(state[0])
    return _params(m)


def test_refresh_replaces_stale_estimates_and_keeps_the_value_anchor():
    trainer, models = _trainer()
    try:
        batch = _batch(trainer)
        before = batch.clone()
        trainer.num_epochs = 1
        trainer.update(batch)
        trainer.refresh_estimates(batch)
        out, terms = _by_hand(batch, models, trainer.loss)
        assert torch.allclose(batch["log_transition_ratio"], out["log_transition_ratio"])
        assert not torch.allclose(batch["log_transition_ratio"], before["log_transition_ratio"])
        assert torch.allclose(batch["advantage"], terms.advantage, atol=1e-6)
        assert not torch.allclose(batch["transition_advantage"], before["transition_advantage"])
        assert torch.equal(batch["state_value"], before["state_value"])  # the clipping anchor
    finally:
        trainer.close()


def test_refresh_keeps_the_behaviour_kernel_in_adversarial_collection():
    trainer, models = _trainer(["adversary.collection=adversarial", "collector=single"])
    try:
        batch = _batch(trainer)
        behaviour = batch["transition_log_prob"].clone()
        trainer.num_epochs = 1
        trainer.update(batch)
        trainer.refresh_estimates(batch)
        assert torch.equal(batch["transition_log_prob"], behaviour)
    finally:
        trainer.close()


@pytest.mark.parametrize("fused", ["true", "false"])
def test_strict_alternation_freezes_each_player_in_the_others_turn(fused):
    trainer, models = _trainer([f"algo.fused_update={fused}", "adversary.alternation=strict"])
    agent = lambda: torch.cat([p.detach().reshape(-1).clone() for p in  # noqa: E731
                               [*models.actor.parameters(), *models.critic.parameters()]])
    adversary = lambda: torch.cat([p.detach().reshape(-1).clone() for p in models.adversary.parameters()])  # noqa: E731
    seen = []

    def spy(t, out, adversary_turn):
        seen.append((adversary_turn, agent(), adversary(), t._spy_batch["log_transition_ratio"].clone()))

    trainer.register_op("after_minibatch", spy)
    try:
        batch = _batch(trainer)
        trainer._spy_batch = batch
        start_agent, start_adv = agent(), adversary()
        prepared_ratio = batch["log_transition_ratio"].clone()
        metrics = trainer.update(batch)
        turns = [s[0] for s in seen]
        assert turns == [True] * 8 + [False] * 8  # 2 epochs x 4 minibatches each, adversary first
        for adversary_turn, a, _d, _ in seen:
            if adversary_turn:
                assert torch.equal(a, start_agent)  # the agent is frozen in the adversary's turn
        adv_after_turn = seen[7][2]
        assert not torch.equal(adv_after_turn, start_adv)
        for _, _, d, ratio in seen[8:]:
            assert torch.equal(d, adv_after_turn)  # ... and the adversary in the agent's
            # the agent trains on estimates under the updated adversary
            assert not torch.equal(ratio, prepared_ratio)
        with torch.no_grad():
            fresh = models.adversary(batch.select(*models.adversary.in_keys, strict=False))["log_transition_ratio"]
        assert torch.allclose(batch["log_transition_ratio"], fresh)
        assert {"loss_objective", "loss_adversary", "kl"} <= set(metrics)
    finally:
        trainer.close()


def test_options_are_validated():
    with pytest.raises(ValueError, match="refresh_estimates"):
        Trainer(None, None, {"agent": None}, total_frames=1, num_epochs=1, minibatch_size=1,
                refresh_estimates="never")
    with pytest.raises(ValueError, match="alternation"):
        Trainer(None, None, {"agent": None}, total_frames=1, num_epochs=1, minibatch_size=1,
                alternation="sometimes")
