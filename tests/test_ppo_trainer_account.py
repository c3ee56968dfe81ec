"""One account of TorchRL's PPOTrainer path (issue 26, item 7): the error messages, docs/CONTRACTS.md
and docs/compose.md all send a TG loss to ``make_tg_ppo_trainer`` (``add_gae=False`` +
``TGValueEstimatorHook``), because ``PPOTrainer(gae=loss.value_estimator)`` re-runs the estimator
once per epoch. The count that backs the docs is measured here."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest
import torch

pytest.importorskip("gymnasium")

from tests.test_torchrl_trainer import BATCH, EPOCHS, MINIBATCH, _collector, _setup  # noqa: E402
from torchrl_tg.objectives import tg_loss  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _texts() -> dict[str, str]:
    return {
        "_NO_TIME_DIM message": tg_loss._NO_TIME_DIM,
        "TGPPOLoss docstring": tg_loss.TGPPOLoss.__doc__,
        "missing transition_advantage message": Path(tg_loss.__file__).read_text().split(
            "is missing: the adversary's loss needs", 1)[1].split(")\n", 1)[0],
        "docs/CONTRACTS.md": (ROOT / "docs" / "CONTRACTS.md").read_text(),
        "docs/compose.md": (ROOT / "docs" / "compose.md").read_text(),
    }


@pytest.mark.parametrize("name", list(_texts()))
def test_every_text_recommends_make_tg_ppo_trainer_and_advises_against_gae_eq(name):
    text = " ".join(_texts()[name].split())
    assert "make_tg_ppo_trainer" in text, name
    for m in re.finditer(r"gae=(?:``)?loss\.value_estimator", text):
        before = text[max(0, m.start() - 40): m.start()]
        assert re.search(r"\bnot\b|\bwould\b|\binstead of\b", before, re.I), (name, before)


def _count_estimator_calls(make_trainer, batches: int) -> int:
    """How many times a trainer of ``batches`` collected batches runs the loss's value estimator."""
    env, loss = _setup()
    est = loss.value_estimator
    calls = [0]
    real_forward = est.forward

    def counting(*args, **kwargs):
        calls[0] += 1
        return real_forward(*args, **kwargs)

    est.forward = counting
    make_trainer(_collector(env, loss, batches), loss).train()
    return calls[0]


def test_gae_eq_runs_the_estimator_once_per_epoch_make_tg_ppo_trainer_once_per_batch():
    from torchrl.trainers.algorithms import PPOTrainer

    from torchrl_tg.adapters.torchrl_trainers import make_tg_ppo_trainer

    batches = 2
    ours = _count_estimator_calls(
        lambda c, loss: make_tg_ppo_trainer(collector=c, loss_module=loss, num_epochs=EPOCHS,
                                            minibatch_size=MINIBATCH), batches)
    assert ours == batches  # once per collected batch, before any update on it

    def torchrl_gae(c, loss):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return PPOTrainer(collector=c, total_frames=BATCH * batches, frame_skip=1, loss_module=loss,
                              optim_steps_per_batch=BATCH // MINIBATCH,
                              optimizer=torch.optim.Adam(loss.parameters()), gae=loss.value_estimator,
                              num_epochs=EPOCHS, batch_size=MINIBATCH, progress_bar=False)

    theirs = _count_estimator_calls(torchrl_gae, batches)
    # once per epoch: EPOCHS calls per batch, all but the first after the networks moved on that batch
    assert theirs == EPOCHS * batches
