"""The Trainer component: stages and their order, the player schedule, argument checks."""

from __future__ import annotations

import pytest
import torch

from torchrl_tg.training.build import from_config
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.trainer import STAGES, PlayerSchedule, Trainer

TINY = ["env=cartpole", "collector.frames_per_batch=128", "collector.total_frames=256", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
        "logger=none", "logger.progress_bar=false"]


@pytest.mark.parametrize("every,steps", [(1, 1), (3, 2)])
def test_schedule_matches_a_loop_reference(every, steps):
    s = PlayerSchedule(update_every=every, steps_per_round=steps)
    turns = [s.adversary_turn(i) for i in range(12)]
    assert turns == [i % every == 0 for i in range(12)]
    assert s.extra_adversary_steps == steps - 1
    off = PlayerSchedule(adversary=False, update_every=every, steps_per_round=steps)
    assert not any(off.adversary_turn(i) for i in range(12)) and off.extra_adversary_steps == 0


def test_schedule_rejects_bad_values():
    with pytest.raises(ValueError, match="update_every"):
        PlayerSchedule(update_every=0)
    with pytest.raises(ValueError, match="steps_per_round"):
        PlayerSchedule(steps_per_round=0)


def test_hooks_run_in_stage_order_once_per_batch(tmp_path):
    trainer, _ = from_config(compose_config([*TINY, "algo=tg_ppo"]), tmp_path)
    calls = []
    trainer.register_op("on_batch", lambda batch: calls.append(("on_batch", batch.numel())))
    trainer.register_op("before_update", lambda: calls.append(("before_update",)))
    trainer.register_op("after_minibatch", lambda t, out, adv: calls.append(("after_minibatch", adv, "loss_adversary" in out)))
    trainer.register_op("add_metrics", lambda t: calls.append(("add_metrics",)) or {"custom/x": 1.0})
    trainer.register_op("log", lambda t, m: calls.append(("log", m["custom/x"])))
    frames = []
    trainer.register_op("after_batch", lambda t: calls.append(("after_batch",)) or frames.append(t.frames))
    try:
        trainer.train()
    finally:
        trainer.close()
    # 2 epochs x 4 minibatches, the adversary on every agent step (strict alternation)
    per_batch = [("on_batch", 128), ("before_update",), *[("after_minibatch", True, True)] * 8,
                 ("add_metrics",), ("log", 1.0), ("after_batch",)]
    assert calls == per_batch * 2
    assert frames == [128, 256]
    assert set(STAGES) == {c[0] for c in calls}


def test_no_adversary_turns_without_an_adversary(tmp_path):
    trainer, _ = from_config(compose_config([*TINY, "algo=ppo", "collector.total_frames=128"]), tmp_path)
    turns = []
    trainer.register_op("after_minibatch", lambda t, out, adv: turns.append((adv, "loss_adversary" in out)))
    try:
        trainer.train()
    finally:
        trainer.close()
    assert turns == [(False, False)] * 8


def test_register_op_names_the_stages():
    trainer = Trainer([], torch.nn.Module(), {"agent": torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1)},
                      total_frames=1, num_epochs=1, minibatch_size=1)
    with pytest.raises(ValueError, match="after_batch.*torchrl_trainers"):  # TorchRL's name is not a stage here
        trainer.register_op("post_steps", print)


def test_constructor_checks():
    opt = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1)
    with pytest.raises(ValueError, match="'agent'"):
        Trainer([], torch.nn.Module(), {"policy": opt}, total_frames=1, num_epochs=1, minibatch_size=1)
    with pytest.raises(ValueError, match="no 'adversary'"):
        Trainer([], torch.nn.Module(), {"agent": opt}, total_frames=1, num_epochs=1, minibatch_size=1,
                schedule=PlayerSchedule(adversary=True))


def test_logger_hook_close_finishes_a_wandb_style_run_and_leaves_csv_alone():
    from types import SimpleNamespace

    from torchrl_tg.training.hooks import LoggerHook

    finished = []
    LoggerHook(SimpleNamespace(experiment=SimpleNamespace(finish=lambda: finished.append(True)))).close()
    assert finished == [True]
    LoggerHook(SimpleNamespace(experiment=object())).close()  # no finish(): nothing to do
