"""Every option of every config group composes, and bad values fail with the field's name."""

from __future__ import annotations

import importlib.util

import pytest
from omegaconf import MISSING, OmegaConf

from torchrl_tg.training.config import _GROUPS as _SCHEMAS
from torchrl_tg.training.config import (
    CONF_DIR,
    ConfigError,
    TrainConfig,
    compose_config,
    has_adversary,
    method_label,
    validate_config,
)

CONF = CONF_DIR
GROUPS = sorted(p.name for p in CONF.iterdir() if p.is_dir())
_compose = compose_config
# config options that need a package outside the `test` extra: (group, option) -> module
_OPTIONAL_BACKENDS = {("logger", "tensorboard"): "tensorboard", ("logger", "mlflow"): "mlflow"}


def test_groups_present():
    assert {"env", "algo", "adversary", "collector", "optim", "logger", "eval"} <= set(GROUPS)


@pytest.mark.parametrize(
    "group,option",
    [(g, p.stem) for g in GROUPS for p in sorted((CONF / g).glob("*.yaml"))],
)
def test_every_option_composes_and_validates(group, option):
    if group == "experiment":  # sweep presets (package _global_), added with +experiment=
        validate_config(_compose([f"+experiment={option}"]))
        return
    cfg = _compose([f"{group}={option}"])
    missing = _OPTIONAL_BACKENDS.get((group, option))
    if missing is not None and importlib.util.find_spec(missing) is None:
        # an optional backend that is not installed (CI's clean install has the `test` extra only):
        # the option composes, and validation refuses it naming the package and the extra to install
        with pytest.raises(ConfigError, match=rf"needs the {missing} package .*\[{option}\]"):
            validate_config(cfg)
        return
    validate_config(cfg)
    assert OmegaConf.select(cfg, group) is not None


def _fields_with_defaults(schema: type, prefix: str = "") -> list[str]:
    """The fields of a schema (and of its nested schemas) that carry a default of their own."""
    import dataclasses

    found = []
    for f in dataclasses.fields(schema):
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
            found += _fields_with_defaults(f.default_factory, f"{prefix}{f.name}.")  # a nested schema
        elif f.default is dataclasses.MISSING or f.default != MISSING:
            found.append(prefix + f.name)
    return found


@pytest.mark.parametrize("group", ["train", *sorted(_SCHEMAS)])
def test_schemas_have_no_defaults(group):
    """The YAML files are the one source of defaults: every schema field is ``MISSING``."""
    schema = TrainConfig if group == "train" else _SCHEMAS[group]
    assert _fields_with_defaults(schema) == []


@pytest.mark.parametrize(
    "overrides",
    [[]] + [[f"+experiment={p.stem}"] if g == "experiment" else [f"{g}={p.stem}"]
            for g in GROUPS for p in sorted((CONF / g).glob("*.yaml"))],
)
def test_every_option_sets_every_field(overrides):
    """Composing any option leaves no schema field unset (so its YAML sets all of them)."""
    assert OmegaConf.missing_keys(_compose(overrides)) == set()


def test_a_field_left_out_of_its_yaml_is_missing(tmp_path):
    import shutil

    conf = shutil.copytree(CONF, tmp_path / "conf")
    path = conf / "eval" / "default.yaml"
    path.write_text("".join(ln for ln in path.read_text().splitlines(keepends=True)
                            if not ln.startswith("episodes:")))
    assert OmegaConf.missing_keys(compose_config([], config_dir=conf)) == {"eval.episodes"}


def test_typo_fails_at_composition():
    from omegaconf.errors import ConfigKeyError

    with pytest.raises(Exception) as err:
        _compose(["algo.gama=0.9"])
    assert "gama" in str(err.value) or isinstance(err.value, ConfigKeyError)


def test_wrong_type_fails_at_composition():
    with pytest.raises(Exception) as err:
        _compose(["algo.num_epochs=ten"])
    assert "num_epochs" in str(err.value)


@pytest.mark.parametrize(
    "overrides,field",
    [
        (["env.id=NoSuchEnv-v0", "env.noise.velocity_indices=null"], "env.id"),
        (["env.noise.std=-0.1"], "env.noise.std"),
        (["env.noise.distribution=laplace"], "env.noise.distribution"),
        (["collector.total_frames=1000"], "collector.total_frames"),
        (["algo=tg_ppo", "adversary.num_sigma_points=8"], "adversary.num_sigma_points"),
        (["algo=tg_ppo", "adversary.std=0.02"], "adversary.std"),
        (["algo=tg_ppo", "env.noise.distribution=uniform"], "env.noise.distribution"),
        (["env.noise.kl_radius=-0.1"], "env.noise.kl_radius"),
        (["env.noise.distribution=kl_ball", "env.noise.kl_radius=-0.1"], "env.noise.kl_radius"),
        (["env.noise.distribution=kl_ball", "env.noise.std=0"], "env.noise.std"),
        (["env.noise.distribution=kl_ball", "env.noise.num_sigma_points=4"], "env.noise.num_sigma_points"),
        (["env.noise.distribution=kl_ball", "env.noise.velocity_indices=[0]", "env.noise.kl_radius=1"],
         "env.noise.kl_radius"),  # one dim: beyond -log of the largest nominal cell probability
        (["algo=tg_ppo", "env.noise.distribution=kl_ball"], "env.noise.distribution"),
        (["algo=tg_ppo", "adversary.ratio_mode=approx"], "adversary.ratio_mode"),
        (["collector.frames_per_batch=2000", "collector.num_envs=3"], "collector.frames_per_batch"),
        (["algo.num_minibatches=30"], "algo.num_minibatches"),
        (["device=tpu"], "device"),
    ],
)
def test_bad_values_name_the_field(overrides, field):
    cfg = _compose(overrides)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        validate_config(cfg)


@pytest.mark.parametrize("agent", ["ppo", "ac", "pg"])
def test_algorithm_and_adversary_are_separate_choices(agent):
    """``algo=tg_<agent>`` is a preset: exactly ``algo=<agent> adversary=tg`` (Algorithms 1-3)."""
    preset = _compose([f"algo=tg_{agent}"])
    explicit = _compose([f"algo={agent}", "adversary=tg"])
    assert OmegaConf.to_container(preset) == OmegaConf.to_container(explicit)
    assert preset.algo.name == agent and has_adversary(preset) and method_label(preset) == f"tg_{agent}"
    plain = _compose([f"algo={agent}"])
    assert not has_adversary(plain) and method_label(plain) == agent
    assert OmegaConf.to_container(plain.algo) == OmegaConf.to_container(preset.algo)
    # the command line still wins over the preset
    assert not has_adversary(_compose([f"algo=tg_{agent}", "adversary=none"]))


def test_run_directory_is_named_after_the_method():
    cfg = compose_config(["algo=tg_ppo", "env=cartpole"], return_hydra_config=True)
    assert cfg.hydra.run.dir.endswith("_tg_ppo-kl0.1_cartpole_gaussian0.01_s0")  # default_run_name


def test_unknown_algorithm_points_to_the_adversary_choice():
    cfg = _compose(["algo.name=tg_ppo"])
    with pytest.raises(ConfigError, match="adversary=tg"):
        validate_config(cfg)


def test_baselines_are_noise_settings_of_ppo():
    for dist in ("none", "gaussian", "uniform"):
        cfg = _compose(["algo=ppo", f"env.noise.distribution={dist}"])
        validate_config(cfg)
        assert cfg.algo.name == "ppo" and cfg.env.noise.distribution == dist


def test_cleanrl_defaults():
    cfg = _compose()
    assert cfg.collector.frames_per_batch == 2048
    assert (cfg.algo.num_epochs, cfg.algo.num_minibatches) == (10, 32)
    assert (cfg.optim.lr, cfg.optim.anneal_lr, cfg.optim.max_grad_norm) == (3e-4, True, 0.5)
    assert (cfg.algo.gamma, cfg.algo.lmbda, cfg.algo.clip_epsilon) == (0.99, 0.95, 0.2)
    assert list(cfg.algo.hidden_sizes) == [64, 64] and cfg.algo.activation == "tanh"
    assert cfg.algo.normalize_observations


def test_constructor_keywords_have_config_fields():
    """Each keyword of the configured constructors is reachable from the config."""
    import inspect

    from torchrl_tg.envs import NoisyVelocity
    from torchrl_tg.modules import make_transition_adversary

    cfg = _compose()
    noise_fields = set(cfg.env.noise.keys())
    nv = {p for p in inspect.signature(NoisyVelocity.__init__).parameters if not p.endswith("_key")}
    nv -= {"self", "seed", "noise_source"}  # tensordict key names stay at their defaults
    assert nv <= noise_fields, nv - noise_fields
    adv = set(inspect.signature(make_transition_adversary).parameters)
    # shapes come from the env's specs, the normaliser is shared, std is env.noise.std
    adv -= {"observation_dim", "action_dim", "velocity_dim", "normalizer", "device", "std", "activation"}
    renamed = {"hidden_sizes": "hidden_sizes", "num_sigma_points": "num_sigma_points", "ratio_mode": "ratio_mode"}
    assert {renamed.get(a, a) for a in adv} <= set(cfg.adversary.keys()), adv


def test_composes_beside_torchrl_config_system():
    """TorchRL's config system registers logger/csv and logger/wandb in Hydra's ConfigStore; our
    files of the same names must still compose (Hydra would otherwise merge the two)."""
    from hydra.core.config_store import ConfigStore

    import torchrl_tg.adapters.torchrl_configs  # noqa: F401  (registers TorchRL's nodes)

    assert "csv.yaml" in ConfigStore.instance().repo["logger"]
    for logger in ("csv", "wandb", "none"):
        cfg = _compose([f"logger={logger}"])
        validate_config(cfg)
        assert cfg.logger.backend == logger
    assert "csv.yaml" in ConfigStore.instance().repo["logger"]  # restored for TorchRL's users
