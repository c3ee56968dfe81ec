"""Bad input fails early and clearly (issue 26, item 5): each case raises an error naming the
argument, where it used to be accepted and silently wrong (or failed deep inside torch/gymnasium)."""

from __future__ import annotations

import sys

import pytest
import torch

from torchrl_tg.training.config import compose_config
from torchrl_tg.training.factories import check_env_id, make_single_env

TINY = [
    "env=cartpole",
    "collector.frames_per_batch=64",
    "collector.total_frames=64",
    "algo.num_epochs=1",
    "algo.num_minibatches=2",
    "eval.episodes=1",
    "eval.max_steps=10",
    "eval.interval=64",
    "logger.progress_bar=false",
]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One CartPole PPO run of one 64-frame batch (about a second)."""
    from torchrl_tg.training.job import run

    folder = tmp_path_factory.mktemp("run") / "cartpole"
    run(compose_config(TINY), folder)
    return folder


# ------------------------------------------------------------------ env.id names a module to import
def test_an_env_id_with_a_module_is_refused_before_any_import(monkeypatch):
    monkeypatch.delitem(sys.modules, "tg_never_imported", raising=False)
    with pytest.raises(ValueError, match=r"env.id='tg_never_imported:Foo-v0' names a module"):
        check_env_id("tg_never_imported:Foo-v0")
    cfg = compose_config(TINY).env
    cfg.id = "tg_never_imported:Foo-v0"  # what a checkpoint's config could say
    with pytest.raises(ValueError, match="env.id"):
        make_single_env(cfg)
    assert "tg_never_imported" not in sys.modules


def test_the_evaluation_refuses_a_checkpoint_whose_env_id_imports_a_module(tiny_run, tmp_path, monkeypatch):
    monkeypatch.delitem(sys.modules, "this", raising=False)
    from torchrl_tg.evaluation.runs import RunError, load_run
    from torchrl_tg.run_folder import RunFolder

    payload = torch.load(RunFolder(tiny_run).checkpoint, weights_only=False)
    payload["config"]["env"]["id"] = "this:Foo-v0"
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    with pytest.raises(RunError, match=r"env.id='this:Foo-v0' names a module to import \('this'\)"):
        load_run(bad)
    assert "this" not in sys.modules


# ------------------------------------------------------------------ ratio-weighted GAE's arguments
def _gae_inputs(shape=(3, 7, 1)):
    g = torch.Generator().manual_seed(0)
    v, nv, r = (torch.randn(shape, generator=g) for _ in range(3))
    done = torch.rand(shape, generator=g) < 0.2
    return v, nv, r, done, 0.1 * torch.randn(shape, generator=g)


@pytest.mark.parametrize("fn_name", ["ratio_weighted_gae", "ratio_weighted_gae_terms", "ratio_weighted_gae_loop"])
def test_seven_positional_arguments_are_refused_eight_still_work(fn_name):
    from torchrl_tg.objectives import functional

    fn = getattr(functional, fn_name)
    v, nv, r, done, lr = _gae_inputs()
    with pytest.raises(ValueError, match="7th positional argument is ambiguous.*terminated= and log_ratio="):
        fn(0.9, 0.8, v, nv, r, done, lr)  # the log-ratio would be read as terminated
    old = fn(0.9, 0.8, v, nv, r, done, done, lr)  # the form every existing caller uses
    new = fn(0.9, 0.8, v, nv, r, done, terminated=done, log_ratio=lr)
    assert all(torch.equal(a, b) for a, b in zip(old, new))
    with pytest.raises(TypeError, match="by position and by keyword"):
        fn(0.9, 0.8, v, nv, r, done, done, lr, log_ratio=lr)


def test_a_log_ratio_given_as_terminated_is_refused():
    from torchrl_tg.objectives import ratio_weighted_gae

    v, nv, r, done, lr = _gae_inputs()
    with pytest.raises(ValueError, match=r"terminated must be boolean.*log_ratio= by keyword"):
        ratio_weighted_gae(0.9, 0.8, v, nv, r, done, terminated=lr)
    with pytest.raises(ValueError, match="done must be boolean"):
        ratio_weighted_gae(0.9, 0.8, v, nv, r, lr)
    # 0/1 numbers are flags
    a, _ = ratio_weighted_gae(0.9, 0.8, v, nv, r, done.float(), log_ratio=lr)
    b, _ = ratio_weighted_gae(0.9, 0.8, v, nv, r, done, log_ratio=lr)
    assert torch.equal(a, b)


@pytest.mark.parametrize("name, kwargs", [
    ("gamma", dict(gamma=1.5)), ("gamma", dict(gamma=-0.1)), ("gamma", dict(gamma=float("nan"))),
    ("gamma", dict(gamma=torch.tensor([0.9, 1.2]))), ("lmbda", dict(lmbda=2.0)),
    ("ratio_clip", dict(ratio_clip=0.0)), ("state_ratio_clip", dict(state_ratio_clip=-1.0)),
])
def test_out_of_range_scalars_are_named(name, kwargs):
    from torchrl_tg.objectives import ratio_weighted_gae

    v, nv, r, done, lr = _gae_inputs()
    args = dict(gamma=0.9, lmbda=0.8) | kwargs
    gamma, lmbda = args.pop("gamma"), args.pop("lmbda")
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        ratio_weighted_gae(gamma, lmbda, v, nv, r, done, log_ratio=lr, **args)


def test_a_batch_time_tensor_without_its_feature_dim_is_refused_with_the_shapes():
    from torchrl_tg.objectives import ratio_weighted_gae

    v, nv, r, done, lr = (t.squeeze(-1) for t in _gae_inputs())  # [B=3, T=7]
    with pytest.raises(ValueError, match=r"shape \[3, 7\].*\[T=3, F=7\].*unsqueeze\(-1\)"):
        ratio_weighted_gae(0.9, 0.8, v, nv, r, done, log_ratio=lr)
    with pytest.raises(ValueError, match=r"\[T=7, F=3\]"):  # time_dim=-1 reads [F, T]
        ratio_weighted_gae(0.9, 0.8, v, nv, r, done, log_ratio=lr, time_dim=-1)
    ratio_weighted_gae(0.9, 0.8, v[0].unsqueeze(-1), nv[0].unsqueeze(-1), r[0].unsqueeze(-1),
                       done[0].unsqueeze(-1), log_ratio=lr[0].unsqueeze(-1))  # [T, 1] is fine
    with pytest.raises(ValueError, match=r"share one shape.*log_ratio=\[7, 3, 1\]"):
        ratio_weighted_gae(0.9, 0.8, *(t.unsqueeze(-1) for t in (v, nv, r, done)),
                           log_ratio=lr.t().unsqueeze(-1))
    with pytest.raises(ValueError, match="time_dim=3 is out of range"):
        ratio_weighted_gae(0.9, 0.8, *(t.unsqueeze(-1) for t in (v, nv, r, done)), time_dim=3)


# ------------------------------------------------------------------ the adversary's inputs
def _adversary_td(obs_dim=4, batch=(5,)):
    from tensordict import TensorDict

    td = TensorDict(observation=torch.randn(*batch, obs_dim), action=torch.randn(*batch, 1), batch_size=batch)
    td["next", "transition_noise"] = 0.1 * torch.randn(*batch, 2)
    return td


@pytest.mark.parametrize("key", ["observation", ("next", "transition_noise")])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_adversary_inputs_are_named(key, value):
    from torchrl_tg.modules import make_transition_adversary

    adv = make_transition_adversary(4, 1, velocity_dim=2, std=0.1)
    td = _adversary_td()
    td[key][2, 0] = value
    with pytest.raises(ValueError, match=rf"{key!r}.*non-finite".replace("(", r"\(").replace(")", r"\)")):
        adv(td)
    adv(_adversary_td())  # finite inputs pass


def test_an_observation_of_the_wrong_size_is_named_with_both_sizes():
    from torchrl_tg.modules import ObservationNormalizer, make_transition_adversary

    adv = make_transition_adversary(4, 1, velocity_dim=2, std=0.1)
    with pytest.raises(ValueError, match=r"'observation' has 6 features \(shape \[5, 6\]\), but the adversary takes 4"):
        adv(_adversary_td(obs_dim=6))
    with pytest.raises(ValueError, match="takes 4"):  # the per-step noise source too
        adv.noise_source()(_adversary_td(obs_dim=6))
    normed = make_transition_adversary(4, 1, velocity_dim=2, std=0.1, normalizer=ObservationNormalizer(4))
    with pytest.raises(ValueError, match=r"has 3 features.*takes 4 \(its normalizer's input size\)"):
        normed(_adversary_td(obs_dim=3))


def test_an_adversary_of_another_std_is_refused_by_the_env_and_the_collector():
    from torchrl_tg.collectors import VectorCollector
    from torchrl_tg.envs import NoisyVelocity
    from torchrl_tg.modules import make_transition_adversary

    gym = pytest.importorskip("gymnasium")
    adv = make_transition_adversary(4, 2, velocity_dim=2, std=0.05)
    with pytest.raises(ValueError, match=r"NoisyVelocity: the noise_source's adversary has std=0.05 but std=0.01"):
        NoisyVelocity(0.01, noise_source=adv.noise_source())
    transform = NoisyVelocity(0.01)
    with pytest.raises(ValueError, match="std=0.05 but std=0.01"):
        transform.set_noise_source(adv.noise_source())
    NoisyVelocity(0.05, noise_source=adv.noise_source())  # equal stds pass
    policy = torch.nn.Identity()
    with pytest.raises(ValueError, match="VectorCollector: .*std=0.05 but noise_std=0.01"):
        VectorCollector([lambda: gym.make("CartPole-v1")], policy, frames_per_batch=4, total_frames=4,
                        noise_std=0.01, noise_source=adv.noise_source())


def test_identically_seeded_workers_are_warned_about():
    pytest.importorskip("gymnasium")
    from torchrl.envs import SerialEnv, TransformedEnv
    from torchrl.envs.libs.gym import GymEnv

    from torchrl_tg.envs import NoisyVelocity

    def same_seed():
        return TransformedEnv(GymEnv("CartPole-v1"), NoisyVelocity(0.01, seed=3))

    env = SerialEnv(2, same_seed)
    with pytest.warns(UserWarning, match=r"NoisyVelocity\(seed=3\).*same noise.*seed=None"):
        env.set_seed(0)
    env.close()

    def own_seed():  # seed=None: the batched env's set_seed gives each its own stream, no warning
        return TransformedEnv(GymEnv("CartPole-v1"), NoisyVelocity(0.01))

    env = SerialEnv(2, own_seed)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        env.set_seed(0)
    env.close()


def test_repeated_collector_seeds_are_warned_about():
    gym = pytest.importorskip("gymnasium")
    from torchrl_tg.collectors import VectorCollector

    with pytest.warns(UserWarning, match=r"seeds \[1, 1\] repeat"):
        VectorCollector([lambda: gym.make("CartPole-v1")] * 2, torch.nn.Identity(), frames_per_batch=4,
                        total_frames=4, noise_std=0.01, seed=[1, 1])


# ------------------------------------------------------------------ non-finite stop, full disk
def _poisoned_trainer(tmp_path, at_iteration):
    from torchrl_tg.training.build import from_config

    cfg = compose_config(TINY + ["collector.total_frames=192", "checkpoint_interval=64"])
    trainer, _ = from_config(cfg, tmp_path)

    def poison(batch):
        if trainer.iteration == at_iteration:
            batch["next", "reward"][..., 0, :] = float("nan")

    trainer.register_op("on_batch", poison)
    return trainer


@pytest.mark.parametrize("at_iteration", [1, 2])
def test_the_non_finite_stop_names_a_checkpoint_only_if_one_exists(tmp_path, at_iteration):
    from torchrl_tg.training.trainer import NonFiniteError

    trainer = _poisoned_trainer(tmp_path, at_iteration)
    expected = (r"no checkpoint had been written yet" if at_iteration == 1
                else rf"the last checkpoint \({tmp_path / 'checkpoints' / 'last.pt'}\) is the last good state")
    with pytest.raises(NonFiniteError, match=expected):
        try:
            trainer.train()
        finally:
            trainer.close()


def _fail_like_a_full_disk(monkeypatch):
    """``torch.save`` writes part of its file, then fails as torch's zip writer does on a full disk
    (the genuine C++ error: the rest of the payload written to /dev/full)."""
    import os

    if not os.path.exists("/dev/full"):
        pytest.skip("needs /dev/full to raise torch's own write error")
    real_save = torch.save

    def save(obj, f, *args, **kwargs):
        with open(f, "wb") as fh:
            fh.write(b"PK partial")
        real_save(obj, "/dev/full", *args, **kwargs)

    monkeypatch.setattr(torch, "save", save)


def test_a_full_disk_gives_one_line_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    from torchrl_tg.training.checkpoint import CheckpointError, save_checkpoint

    path = tmp_path / "checkpoints" / "last.pt"
    kw = dict(config={"a": 1}, models_state={"w": torch.ones(3)}, optimizers={}, iteration=1)
    save_checkpoint(path, frames=64, **kw)
    _fail_like_a_full_disk(monkeypatch)
    with pytest.raises(CheckpointError) as info:
        save_checkpoint(path, frames=128, **kw)
    message = str(info.value)
    assert "\n" not in message and "write failed" in message and "the previous last.pt is kept" in message
    assert "MiB free there" in message and str(path) in message
    monkeypatch.undo()
    assert torch.load(path, weights_only=True)["frames"] == 64
    assert not path.with_suffix(".pt.tmp").exists()
    other = tmp_path / "denied" / "last.pt"
    other.parent.mkdir()
    monkeypatch.setattr(torch, "save", lambda *a, **k: (_ for _ in ()).throw(PermissionError(13, "Permission denied")))
    with pytest.raises(CheckpointError, match=r"\(Permission denied; .*\); no last.pt was written"):
        save_checkpoint(other, frames=64, **kw)


def test_a_full_disk_during_training_stops_in_one_line_with_the_checkpoint_before(tmp_path, monkeypatch):
    """The trainer's periodic save fails on the 2nd batch: CheckpointError (what train.py prints as one
    line), and checkpoints/last.pt is still batch 1's."""
    from torchrl_tg.training.build import from_config
    from torchrl_tg.training.checkpoint import CheckpointError

    cfg = compose_config(TINY + ["collector.total_frames=192", "checkpoint_interval=64"])
    trainer, _ = from_config(cfg, tmp_path)
    trainer.register_op("on_batch", lambda batch: trainer.iteration == 2 and _fail_like_a_full_disk(monkeypatch))
    with pytest.raises(CheckpointError, match="write failed.*the previous last.pt is kept"):
        try:
            trainer.train()
        finally:
            trainer.close()
    monkeypatch.undo()
    assert torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)["frames"] == 64
