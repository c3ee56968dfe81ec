"""Typed schemas for the Hydra configuration tree in ``conf/``.

Each config group (``env``, ``algo``, ``adversary``, ``collector``, ``optim``, ``logger``, ``eval``)
has one dataclass schema here, registered in Hydra's ConfigStore as ``<group>/<group>_schema``.
Every option file in ``conf/<group>/`` starts with ``defaults: [<group>_schema, _self_]``, so a
misspelt key or a value of the wrong type fails when the config is composed, before any
environment is built. :func:`validate_config` then checks the values (ranges, cross-field
consistency) and raises a :class:`ConfigError` that names the offending field.

The schemas give types only: every field is ``MISSING`` (as BenchMARL's), so the YAML files in
``conf/`` are the one source of defaults, and an option file that leaves a field out fails when
composed (``tests/test_config.py`` composes every option and checks that nothing is missing).

Examples:
    >>> from torchrl_tg.training.config import register_configs
    >>> register_configs()  # idempotent; ``train.py`` calls it before ``@hydra.main``
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import MISSING

#: agent algorithms (``algo.name``); the adversary is a separate choice (``adversary.name``).
ALGORITHMS = ("ppo", "ac", "pg")
ADVERSARIES = ("tg", "none")
NOISE_DISTRIBUTIONS = ("gaussian", "uniform", "kl_ball", "none")
RATIO_MODES = ("exact", "thesis")
COLLECTION_MODES = ("nominal", "adversarial")
ESTIMATE_REFRESH = ("batch", "epoch")
ALTERNATIONS = ("simultaneous", "strict")
LOGGER_BACKENDS = ("csv", "tensorboard", "mlflow", "wandb", "none")
COLLECTOR_BACKENDS = ("single", "multisync", "vector")


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field."""


@dataclass
class NoiseConfig:
    """Transition noise added to the simulator velocities after every step (thesis 4.2)."""

    distribution: str = MISSING
    std: float = MISSING
    velocity_indices: list[int] | None = MISSING
    kl_radius: float = MISSING  # kl_ball: KL of each episode's kernel, nats per step summed over dims
    num_sigma_points: int = MISSING  # kl_ball: cells per velocity dim (TG's adversary.num_sigma_points)


@dataclass
class EnvConfig:
    """The environment node: a gymnasium id wrapped by TorchRL's ``GymEnv`` plus ``NoisyVelocity``."""

    name: str = MISSING
    id: str = MISSING
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    max_episode_steps: int | None = MISSING


@dataclass
class AlgoConfig:
    """Agent hyperparameters (``conf/algo/*.yaml``; ``ppo.yaml`` holds CleanRL's ``ppo_continuous_action``)."""

    name: str = MISSING  # the agent's algorithm: ppo | ac | pg (TG variants: adversary=tg)
    gamma: float = MISSING
    lmbda: float = MISSING
    clip_epsilon: float | None = MISSING
    clip_value: float | None = MISSING
    num_epochs: int = MISSING
    num_minibatches: int = MISSING
    entropy_coeff: float = MISSING
    critic_coeff: float = MISSING
    normalize_advantage: bool = MISSING
    loss_critic_type: str = MISSING
    hidden_sizes: list[int] = MISSING
    activation: str = MISSING
    normalize_observations: bool = MISSING
    normalize_rewards: bool = MISSING
    fused_update: bool = MISSING


@dataclass
class AdversaryConfig:
    """The transition adversary p~_theta: ``name=tg`` trains it, ``name=none`` has no adversary.

    ``conf/adversary/tg.yaml`` explains each field.
    """

    name: str = MISSING
    num_sigma_points: int = MISSING
    std: float | None = MISSING  # null: the env's noise std; another value must equal it
    beta: float = MISSING
    ratio_mode: str = MISSING
    ratio_clip: float | None = MISSING
    state_correction: bool = MISSING
    state_ratio_clip: float | None = MISSING
    lr: float = MISSING
    steps_per_round: int = MISSING
    update_every: int = MISSING  # adversary steps on every n-th agent minibatch step (1: Algorithm 3)
    collection: str = MISSING  # nominal | adversarial
    clip_epsilon: float | None = MISSING  # PPO's clipped surrogate for the adversary; null: none
    hidden_sizes: list[int] = MISSING
    # KL budget (torchrl_tg.objectives.kl_budget): null keeps the fixed beta above
    kl_target: float | None = MISSING  # nats per visited step, summed over velocity dims
    kl_per_dim: bool = MISSING  # kl_target is per velocity dimension
    kl_lr: float = MISSING  # dual step on log beta per unit of log(KL / target), per adversary turn
    beta_min: float = MISSING
    beta_max: float = MISSING
    ess_warning: float | None = MISSING  # warn when the horizon ESS falls below this; null: never
    estimate_refresh: str = MISSING  # batch | epoch: when the ratio-weighted estimates are recomputed
    alternation: str = MISSING  # simultaneous | strict (adversary phase, then agent phase)


@dataclass
class CollectorConfig:
    """Data collection: TorchRL ``Collector`` (``single``), ``MultiSyncCollector`` (``multisync``) or
    torchrl_tg's lean in-process ``VectorCollector`` (``vector``: the same data without per-step
    TensorDicts; its speed: ``docs/results/throughput.md``)."""

    backend: str = MISSING
    num_envs: int = MISSING
    num_workers: int = MISSING
    frames_per_batch: int = MISSING
    total_frames: int = MISSING


@dataclass
class OptimConfig:
    """Adam for the agent; the adversary's learning rate lives in ``adversary.lr``."""

    lr: float = MISSING
    eps: float = MISSING
    anneal_lr: bool = MISSING
    max_grad_norm: float | None = MISSING


@dataclass
class LoggerConfig:
    """Metrics backend: CSV (``conf/config.yaml``'s choice, no account), TensorBoard or MLflow
    (TorchRL's loggers; the ``tensorboard`` / ``mlflow`` extras), wandb (offline unless
    ``mode=online``) or none.

    ``group`` and ``job_type`` are wandb's (the other backends ignore them). ``conf/logger/wandb.yaml``
    sets ``group: ${tg_wandb_group:}`` (:func:`default_wandb_group`): the sweep's folder in a Hydra
    multirun, so every job of one sweep shares a group; a seed group's label with ``num_seeds > 1``,
    so its seeds share one; else none. Any string on the command line wins (``logger.group=null``: none).
    """

    backend: str = MISSING
    project: str = MISSING
    mode: str = MISSING
    log_interval: int = MISSING
    progress_bar: bool = MISSING
    group: str | None = MISSING
    job_type: str = MISSING


@dataclass
class EvalConfig:
    """Periodic deterministic evaluation under the training noise."""

    interval: int = MISSING
    episodes: int = MISSING
    max_steps: int = MISSING


@dataclass
class TrainConfig:
    """The primary config (``conf/config.yaml``)."""

    env: EnvConfig = MISSING
    algo: AlgoConfig = MISSING
    adversary: AdversaryConfig = MISSING
    collector: CollectorConfig = MISSING
    optim: OptimConfig = MISSING
    logger: LoggerConfig = MISSING
    eval: EvalConfig = MISSING
    seed: int = MISSING
    device: str = MISSING
    torch_threads: int = MISSING
    checkpoint_interval: int = MISSING
    resume: str | None = MISSING
    stop_after_frames: int | None = MISSING  # end early (for tests / pre-emption), checkpointing first
    run_name: str | None = MISSING
    num_seeds: int = MISSING  # S > 1: seeds seed..seed+S-1 trained in one process (torchrl_tg.training.seeds)
    keep_checkpoints: bool = MISSING  # also keep the policy at every checkpoint (checkpoints/history/)
    extend_budget: bool = MISSING  # let collector.total_frames grow past a continued run's (recorded)


_GROUPS: dict[str, type] = {
    "env": EnvConfig,
    "algo": AlgoConfig,
    "adversary": AdversaryConfig,
    "collector": CollectorConfig,
    "optim": OptimConfig,
    "logger": LoggerConfig,
    "eval": EvalConfig,
}


def _get(cfg: Any, dotted: str) -> Any:
    node = cfg
    for part in dotted.split("."):
        try:
            node = node[part]
        except (KeyError, TypeError, AttributeError):
            return None
    return node


def has_adversary(cfg: Any) -> bool:
    """Whether a run trains a transition adversary (``adversary.name == "tg"``).

    ``cfg`` is a DictConfig or a plain dict (a checkpoint's or ``summary.json``'s ``config``).
    """
    return _get(cfg, "adversary.name") == "tg"


def method_label(cfg: Any) -> str:
    """The thesis's name of a run's method: ``tg_ppo``, ``ppo``, ``tg_ac``, ``ac``, ``tg_pg``, ``pg``.

    Examples:
        >>> method_label({"algo": {"name": "ppo"}, "adversary": {"name": "tg"}})
        'tg_ppo'
        >>> method_label({"algo": {"name": "ac"}, "adversary": {"name": "none"}})
        'ac'
    """
    algo = str(_get(cfg, "algo.name"))
    return f"tg_{algo}" if has_adversary(cfg) else algo


def _number(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def default_run_name(cfg: Any, *, seeds: str | None = None) -> str:
    """A run's name from what tells runs apart: method, adversary size, env, noise, seed.

    ``<method>[-kl<target>[pd] | -beta<beta>]_<env>_<distribution><std>_s<seed>``: the adversary's
    KL budget (``pd``: per velocity dimension) or its fixed beta; the velocity noise's
    distribution and std (``nonoise`` without noise; ``kl_ball`` adds ``r<kl_radius>``), so PPO,
    DR-G and DR-U, or two TG budgets, have different names. ``seeds`` replaces the seed (a group: ``"0-14"``).

    Examples:
        >>> default_run_name({"algo": {"name": "ppo"}, "adversary": {"name": "tg", "kl_target": 0.1,
        ...                   "kl_per_dim": False}, "env": {"name": "hopper",
        ...                   "noise": {"distribution": "gaussian", "std": 0.01}}, "seed": 3})
        'tg_ppo-kl0.1_hopper_gaussian0.01_s3'
        >>> default_run_name({"algo": {"name": "ppo"}, "adversary": {"name": "none"}, "env": {"name": "hopper",
        ...                   "noise": {"distribution": "uniform", "std": 0.01}}, "seed": 0})
        'ppo_hopper_uniform0.01_s0'
    """
    method = method_label(cfg)
    if has_adversary(cfg):
        target = _get(cfg, "adversary.kl_target")
        if target is not None:
            method += f"-kl{_number(target)}{'pd' if _get(cfg, 'adversary.kl_per_dim') else ''}"
        else:
            method += f"-beta{_number(_get(cfg, 'adversary.beta'))}"
    distribution = _get(cfg, "env.noise.distribution")
    noise = "nonoise" if distribution in (None, "none") else f"{distribution}{_number(_get(cfg, 'env.noise.std'))}"
    if distribution == "kl_ball":
        noise += f"r{_number(_get(cfg, 'env.noise.kl_radius'))}"
    seed = seeds if seeds is not None else _get(cfg, "seed")
    return f"{method}_{_get(cfg, 'env.name')}_{noise}_s{seed}"


def default_run_dir(resume: Any, new: str) -> str:
    """``hydra.run.dir``: the folder ``resume`` names (a run or group folder, or a checkpoint file's
    run folder), so that ``train.py resume=<dir>`` continues in that folder; else ``new``."""
    if resume is None:
        return new
    from torchrl_tg.run_folder import RunFolder

    p = Path(str(resume))
    return str(RunFolder.of_checkpoint(p).path if p.suffix == ".pt" else p)


def default_wandb_group(cfg: Any) -> str | None:
    """The default wandb group of a run: one group per command that trains several runs.

    - in a Hydra multirun job: the sweep's folder (``hydra.sweep.dir`` as configured, e.g.
      ``multirun/2026-12-16/10-00-00``), shared by every job of the sweep;
    - with ``num_seeds > 1`` (one process, one folder per seed): the run folder (``hydra.run.dir``)
      inside a Hydra app, else ``run_name`` if set, else ``<method>_<env>_s<first>-<last>``; every
      seed folder's logger gets the same group, because
      :func:`~torchrl_tg.training.seeds.seed_config` resolves the group's config before it splits it
      into seeds;
    - else ``None`` (a single run needs no group).

    Examples:
        >>> default_wandb_group({"algo": {"name": "ppo"}, "adversary": {"name": "tg"},
        ...                      "env": {"name": "hopper"}, "seed": 3, "num_seeds": 4, "run_name": None})
        'tg_ppo_hopper_s3-6'
        >>> default_wandb_group({"seed": 0, "num_seeds": 1}) is None
        True
    """
    hydra_dirs = _hydra_dirs()
    if hydra_dirs is not None and hydra_dirs[0] == "MULTIRUN":
        return hydra_dirs[1]
    num_seeds = int(_get(cfg, "num_seeds") or 1)
    if num_seeds <= 1:
        return None
    if hydra_dirs is not None and hydra_dirs[2]:
        return hydra_dirs[2]
    if _get(cfg, "run_name"):
        return str(_get(cfg, "run_name"))  # the seeds' run names are <run_name>_s<seed>
    seed = int(_get(cfg, "seed") or 0)
    return f"{method_label(cfg)}_{_get(cfg, 'env.name')}_s{seed}-{seed + num_seeds - 1}"


def _hydra_dirs() -> tuple[str, str, str] | None:
    """``(mode, sweep dir, run dir)`` of the running Hydra job, or ``None`` outside a Hydra app."""
    try:
        from hydra.core.hydra_config import HydraConfig

        if not HydraConfig.initialized():
            return None
        hc = HydraConfig.get()
        return str(getattr(hc.mode, "name", hc.mode)), str(hc.sweep.dir), str(hc.run.dir)
    except Exception:  # noqa: BLE001  (a partial Hydra config: behave as outside Hydra)
        return None


def register_configs() -> None:
    """Registers every schema in Hydra's ConfigStore and the ``tg_method`` and ``tg_wandb_group``
    resolvers (idempotent).

    ``${tg_method:${algo.name},${adversary.name}}`` gives :func:`method_label` in config strings
    (run directory names); ``${tg_wandb_group:}`` gives :func:`default_wandb_group` of the config it
    is resolved in (``logger.group`` of ``conf/logger/wandb.yaml``).
    """
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("tg_method"):
        OmegaConf.register_new_resolver(
            "tg_method", lambda algo, adv: method_label({"algo": {"name": algo}, "adversary": {"name": adv}})
        )
    if not OmegaConf.has_resolver("tg_wandb_group"):
        OmegaConf.register_new_resolver("tg_wandb_group", lambda *, _root_: default_wandb_group(_root_))
    if not OmegaConf.has_resolver("tg_run_name"):  # the run's name (default_run_name) in run dirs
        OmegaConf.register_new_resolver("tg_run_name", lambda *, _root_: default_run_name(
            _root_, seeds=(f"{_root_.seed}-{_root_.seed + _root_.num_seeds - 1}" if _root_.num_seeds > 1 else None)))
    if not OmegaConf.has_resolver("tg_run_dir"):  # resume=<dir> continues in <dir>
        OmegaConf.register_new_resolver("tg_run_dir", default_run_dir)

    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    for group, node in _GROUPS.items():
        cs.store(group=group, name=f"{group}_schema", node=node)


#: the repository's ``conf/`` folder (the default of :func:`compose_config`).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def compose_config(overrides: Sequence[str] = (), *, config_dir: str | os.PathLike | None = None,
                   config_name: str = "config", return_hydra_config: bool = False) -> Any:
    """Composes the training config as ``train.py`` would, outside a Hydra app.

    Args:
        overrides: Hydra command-line overrides, e.g. ``["algo=tg_ppo", "env=hopper"]``.

    Keyword Args:
        config_dir: the config folder (default: the repository's ``conf/``).
        config_name: the primary config's name.
        return_hydra_config: include the ``hydra`` node (run directory names, launcher).

    Examples:
        >>> cfg = compose_config(["algo=tg_ppo", "env=cartpole"])
        >>> cfg.algo.name, cfg.adversary.name
        ('ppo', 'tg')
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register_configs()
    if GlobalHydra.instance().is_initialized():  # inside a running Hydra app or another compose
        GlobalHydra.instance().clear()
    config_dir = Path(config_dir or CONF_DIR)
    with without_same_named_schemas(config_dir), \
            initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        return compose(config_name=config_name, overrides=list(overrides),
                       return_hydra_config=return_hydra_config)


@contextlib.contextmanager
def without_same_named_schemas(config_dir: str | os.PathLike = CONF_DIR):
    """Hides ConfigStore entries named like this folder's config files while composing.

    Why: Hydra 1.3 still merges a config file with a ConfigStore node of the same group and name
    ("automatic schema matching"). TorchRL's config system (``torchrl.trainers.algorithms.configs``,
    imported by ``torchrl_tg.adapters.torchrl_configs``) registers ``logger/csv`` and ``logger/wandb``, so in a process
    that loaded it, ``conf/logger/csv.yaml`` would be merged into TorchRL's ``CSVLoggerConfig`` and
    fail. Our files carry their schemas explicitly (``defaults: [<group>_schema, _self_]``).
    ``train.py`` runs its Hydra app inside it too.
    """
    from hydra.core.config_store import ConfigStore

    config_dir = Path(config_dir)
    repo = ConfigStore.instance().repo
    hidden = []
    for group_dir in (p for p in config_dir.iterdir() if p.is_dir()):
        node = repo.get(group_dir.name)
        if not isinstance(node, dict):
            continue
        for f in group_dir.glob("*.yaml"):
            if f.name in node:
                hidden.append((node, f.name, node.pop(f.name)))
    try:
        yield
    finally:
        for node, name, value in hidden:
            node[name] = value


def _check(cond: bool, field_name: str, message: str) -> None:
    if not cond:
        raise ConfigError(f"{field_name}: {message}")


def validate_config(cfg: Any) -> None:
    """Checks values and cross-field consistency; raises :class:`ConfigError` naming the field.

    Runs before any environment is built, so a bad sweep point fails in milliseconds.
    """
    from torchrl_tg.envs.simulators import registered_simulators

    known_ids = {k for k in registered_simulators() if isinstance(k, str)}

    env, algo, adv, col = cfg.env, cfg.algo, cfg.adversary, cfg.collector
    noise = env.noise
    _check(
        noise.distribution in NOISE_DISTRIBUTIONS,
        "env.noise.distribution",
        f"unknown distribution {noise.distribution!r}; expected one of {NOISE_DISTRIBUTIONS}",
    )
    _check(noise.std >= 0, "env.noise.std", f"must be >= 0, got {noise.std}")
    _validate_kl_ball(noise)
    import difflib

    import gymnasium

    _check(
        env.id in gymnasium.envs.registry,
        "env.id",
        f"unknown gymnasium env id {env.id!r}"
        + (f" (did you mean {close[0]!r}?)" if (close := difflib.get_close_matches(
            env.id, list(gymnasium.envs.registry), n=1)) else ""),
    )
    if noise.velocity_indices is None:
        _check(
            env.id in known_ids,
            "env.id",
            f"no velocity table entry for {env.id!r} (known: {sorted(known_ids)}); "
            "set env.noise.velocity_indices or register a simulator adapter",
        )
    _check(
        algo.name in ALGORITHMS,
        "algo.name",
        f"unknown {algo.name!r}; expected one of {ALGORITHMS} (the TG variants are "
        "adversary=tg, or the presets algo=tg_ppo|tg_ac|tg_pg)",
    )
    _check(adv.name in ADVERSARIES, "adversary.name", f"unknown {adv.name!r}; expected {ADVERSARIES}")
    _check(0 < algo.gamma <= 1, "algo.gamma", f"must be in (0, 1], got {algo.gamma}")
    _check(0 <= algo.lmbda <= 1, "algo.lmbda", f"must be in [0, 1], got {algo.lmbda}")
    _check(algo.num_epochs >= 1, "algo.num_epochs", "must be >= 1")
    _check(algo.num_minibatches >= 1, "algo.num_minibatches", "must be >= 1")
    _check(algo.activation in ("tanh", "relu", "elu"), "algo.activation", "tanh, relu or elu")
    _check(col.backend in COLLECTOR_BACKENDS, "collector.backend", f"one of {COLLECTOR_BACKENDS}")
    _check(col.num_envs >= 1, "collector.num_envs", "must be >= 1")
    _check(col.num_workers >= 1, "collector.num_workers", "must be >= 1")
    _check(
        col.frames_per_batch % (col.num_envs * col.num_workers) == 0,
        "collector.frames_per_batch",
        f"{col.frames_per_batch} is not divisible by num_envs * num_workers "
        f"= {col.num_envs * col.num_workers}",
    )
    _check(
        col.total_frames >= col.frames_per_batch,
        "collector.total_frames",
        f"{col.total_frames} is smaller than one batch (collector.frames_per_batch="
        f"{col.frames_per_batch})",
    )
    _check(
        col.frames_per_batch % algo.num_minibatches == 0,
        "algo.num_minibatches",
        f"{algo.num_minibatches} does not divide collector.frames_per_batch={col.frames_per_batch}",
    )
    _check(cfg.optim.lr > 0, "optim.lr", "must be > 0")
    _check(
        cfg.logger.backend in LOGGER_BACKENDS, "logger.backend", f"one of {LOGGER_BACKENDS}"
    )
    _check(cfg.logger.mode in ("offline", "online", "disabled"), "logger.mode", "offline|online|disabled")
    import importlib.util

    for backend, module in (("tensorboard", "tensorboard"), ("mlflow", "mlflow")):
        if cfg.logger.backend == backend:
            _check(importlib.util.find_spec(module) is not None, "logger.backend",
                   f"logger={backend} needs the {module} package (pip install -e \".[{backend}]\")")
    _check(not (cfg.logger.backend == "mlflow" and int(cfg.get("num_seeds", 1)) > 1), "logger.backend",
           "logger=mlflow logs one active MLflow run per process, and num_seeds > 1 trains several "
           "seeds in one process: use logger=tensorboard, csv or wandb for a seed group")
    _check(bool(str(cfg.logger.get("job_type", "train") or "")), "logger.job_type", "must be a non-empty string")
    _check(cfg.device.split(":")[0] in ("cpu", "cuda", "mps"), "device", f"unknown {cfg.device!r}")
    _check(int(cfg.get("num_seeds", 1)) >= 1, "num_seeds", f"must be >= 1, got {cfg.get('num_seeds')}")
    if has_adversary(cfg):
        _check(
            noise.distribution == "gaussian",
            "env.noise.distribution",
            f"adversary=tg reweights Gaussian nominal noise; got {noise.distribution!r}",
        )
        _check(noise.std > 0, "env.noise.std", "adversary=tg needs env.noise.std > 0")
        k = adv.num_sigma_points
        _check(k >= 3 and k % 2 == 1, "adversary.num_sigma_points", f"must be odd and >= 3, got {k}")
        if adv.std is not None:
            _check(
                abs(adv.std - noise.std) <= 1e-12 * max(1.0, noise.std),
                "adversary.std",
                f"adversary.std={adv.std} differs from env.noise.std={noise.std}; the adversary "
                "reweights the env's own noise, so they must match (or leave adversary.std null)",
            )
        _check(adv.ratio_mode in RATIO_MODES, "adversary.ratio_mode", f"one of {RATIO_MODES}")
        _check(adv.collection in COLLECTION_MODES, "adversary.collection", f"one of {COLLECTION_MODES}")
        _check(adv.beta >= 0, "adversary.beta", f"must be >= 0, got {adv.beta}")
        _check(adv.lr > 0, "adversary.lr", "must be > 0")
        _check(adv.steps_per_round >= 1, "adversary.steps_per_round", "must be >= 1")
        _check(adv.update_every >= 1, "adversary.update_every", "must be >= 1")
        _validate_kl_budget(adv)
        if adv.collection == "adversarial" and cfg.device.split(":")[0] != "cpu":
            raise ConfigError(
                "adversary.collection: adversarial collection samples the noise from the adversary "
                "in the CPU collection loop; use device=cpu (or collection=nominal)"
            )
        if adv.collection == "adversarial":
            _check(
                col.backend in ("single", "vector"),
                "adversary.collection",
                "adversarial collection samples noise from the live adversary in-process; "
                "use collector.backend=single or vector",
            )


def _validate_kl_ball(noise: Any) -> None:
    """``env.noise.kl_radius`` / ``num_sigma_points`` (set in every env YAML; used by ``kl_ball``)."""
    import math

    radius = noise.get("kl_radius")
    if radius is not None:
        _check(math.isfinite(radius) and radius >= 0, "env.noise.kl_radius",
               f"must be a finite number >= 0 (nats per step, summed over velocity dims), got {radius}")
    if noise.distribution != "kl_ball":
        return
    _check(radius is not None, "env.noise.kl_radius", "distribution=kl_ball needs a KL radius")
    _check(noise.std > 0, "env.noise.std",
           "distribution=kl_ball reweights Gaussian noise of env.noise.std > 0, got 0")
    k = noise.get("num_sigma_points")
    _check(isinstance(k, int) and k >= 3 and k % 2 == 1, "env.noise.num_sigma_points",
           f"must be odd and >= 3, got {k}")
    if noise.velocity_indices is not None:  # else checked when the collector or transform is built
        from torchrl_tg.envs.kl_ball import KLBall

        dims = len(noise.velocity_indices)
        bound = KLBall(radius, k, noise.std).max_radius(dims)
        _check(radius < bound, "env.noise.kl_radius",
               f"{radius} nats is not below {bound:.4g} ({dims} velocity dims x -log of the largest nominal "
               f"cell probability for {k} sigma points), the radius every random direction reaches")


def _validate_kl_budget(adv: Any) -> None:
    """The KL-budget and estimator options of ``adversary`` (see ``torchrl_tg.objectives.kl_budget``)."""
    import math

    if adv.kl_target is not None:
        _check(math.isfinite(adv.kl_target) and adv.kl_target > 0, "adversary.kl_target",
               f"must be > 0 (nats per step) or null for a fixed beta, got {adv.kl_target}")
        _check(math.isfinite(adv.kl_lr) and adv.kl_lr > 0, "adversary.kl_lr", f"must be > 0, got {adv.kl_lr}")
        _check(adv.beta_min > 0, "adversary.beta_min", f"must be > 0, got {adv.beta_min}")
        _check(adv.beta_max >= adv.beta_min, "adversary.beta_max",
               f"{adv.beta_max} is smaller than adversary.beta_min={adv.beta_min}")
        _check(adv.beta_min <= adv.beta <= adv.beta_max, "adversary.beta",
               f"the initial beta {adv.beta} must lie in [beta_min, beta_max] = [{adv.beta_min}, {adv.beta_max}]")
    if adv.clip_epsilon is not None:
        _check(0 < adv.clip_epsilon < 1, "adversary.clip_epsilon",
               f"must be in (0, 1) (PPO's clip, for the adversary) or null for none, got {adv.clip_epsilon}")
    if adv.ess_warning is not None:
        _check(0 < adv.ess_warning < 1, "adversary.ess_warning",
               f"must be in (0, 1) (a normalised ESS) or null, got {adv.ess_warning}")
    _check(adv.estimate_refresh in ESTIMATE_REFRESH, "adversary.estimate_refresh",
           f"unknown {adv.estimate_refresh!r}; expected one of {ESTIMATE_REFRESH}")
    _check(adv.alternation in ALTERNATIONS, "adversary.alternation",
           f"unknown {adv.alternation!r}; expected one of {ALTERNATIONS}")
