"""Evaluation conditions: velocity noise, parameter shifts and a learned worst-case adversary.

A condition is one cell of the robustness grid. Each has a stable :attr:`name` (the CSV's
``condition`` column and the key a resumed evaluation matches on) and the columns it fills
(:meth:`columns`). :func:`make_conditions` builds the grid from an
:class:`EvaluationConfig`'s options.

- :class:`NoiseCondition`: Gaussian or uniform velocity noise of a given std (the thesis's "1x" and
  "10x" tables use Gaussian 0.01 and 0.1 on MuJoCo; its CartPole grid runs 0.001-0.02). std 0 is
  the noiseless simulator.
- :class:`ShiftCondition`: body masses x ``mass_scale`` and sliding friction x ``friction_scale``
  (optionally damping, gravity, actuator gain; :mod:`torchrl_tg.evaluation.parameter_shift`), under
  one velocity noise for every method (default Gaussian 0.01) or each run's own training noise.
- :class:`AdversaryCondition`: a fresh transition adversary trained against the frozen policy for
  ``frames`` frames with its KL per step held at ``kl_radius`` by dual ascent on ``beta``
  (:func:`torchrl_tg.evaluation.attack.train_adversary`), then the policy evaluated under it.

Examples:
    >>> from torchrl_tg.evaluation.conditions import EvaluationConfig, make_conditions
    >>> cfg = EvaluationConfig(noise=["gaussian"], stds=[0.0, 0.1], mass_scales=[0.5, 1.0],
    ...                        friction_scales=[1.0], attack_kl=[0.01])
    >>> [c.name for c in make_conditions(cfg)]
    ['gaussian_std0', 'gaussian_std0.1', 'shift_m0.5_f1_gaussian_std0.01', 'shift_m1_f1_gaussian_std0.01', 'adversary_kl0.01_g1_l1_si']
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, fields
from typing import Any

from torchrl_tg._kwargs import strict_kwargs

#: Columns every condition fills (empty where a column does not apply to it).
CONDITION_COLUMNS = ("condition", "kind", "noise", "std", "mass_scale", "friction_scale",
                     "kl_radius", "kl_reached", "attack_beta")
SELECTIONS = ("final", "cartpole_rule")


def _num(x: float) -> str:
    """``0.1``, ``0``, ``1.5``: the shortest decimal that reads back as ``x``."""
    return f"{float(x):g}" if float(x) == float(f"{float(x):g}") else repr(float(x))


@dataclass(frozen=True)
class NoiseCondition:
    """Velocity noise of ``distribution`` (``gaussian`` or ``uniform``) with standard deviation ``std``."""

    distribution: str
    std: float
    kind = "noise"

    @property
    def name(self) -> str:
        return f"{self.distribution}_std{_num(self.std)}"

    def columns(self) -> dict[str, Any]:
        return {"noise": self.distribution, "std": self.std}


@dataclass(frozen=True)
class ShiftCondition:
    """Body masses x ``mass_scale``, sliding friction x ``friction_scale`` (and optionally joint
    damping, gravity and actuator gain, :class:`~torchrl_tg.evaluation.parameter_shift.ParameterShift`),
    under velocity noise ``noise`` of std ``std`` for every method, or (``noise=None``) under each
    run's own training noise (the first grid's: vanilla PPO then ran it noise-free and the DR and TG
    runs at their std 0.01, which confounded the comparison).

    Examples:
        >>> ShiftCondition(0.5, 1.0).name, ShiftCondition(0.5, 1.0, "gaussian", 0.01).name
        ('shift_m0.5_f1', 'shift_m0.5_f1_gaussian_std0.01')
        >>> ShiftCondition(1.0, 1.0, "gaussian", 0.01, gravity_scale=1.2).name
        'shift_m1_f1_g1.2_gaussian_std0.01'
        >>> ShiftCondition(1.0, 1.0, "gaussian", 0.01).env_noise({"distribution": "none", "std": 0.0})
        {'distribution': 'gaussian', 'std': 0.01}
    """

    mass_scale: float
    friction_scale: float
    noise: str | None = None
    std: float | None = None
    damping_scale: float = 1.0
    gravity_scale: float = 1.0
    gear_scale: float = 1.0
    kind = "shift"

    @property
    def name(self) -> str:
        name = f"shift_m{_num(self.mass_scale)}_f{_num(self.friction_scale)}"
        for tag, v in (("d", self.damping_scale), ("g", self.gravity_scale), ("a", self.gear_scale)):
            if v != 1.0:
                name += f"_{tag}{_num(v)}"
        return name if self.noise is None else name + f"_{self.noise}_std{_num(self.std or 0.0)}"

    def columns(self) -> dict[str, Any]:
        return {"mass_scale": self.mass_scale, "friction_scale": self.friction_scale}

    def env_noise(self, run_noise: Any) -> dict[str, Any]:
        """The velocity-noise block the shifted episodes run with (``run_noise``: the run's own)."""
        if self.noise is None:
            return {"distribution": run_noise["distribution"], "std": float(run_noise["std"])}
        std = float(self.std or 0.0)
        return {"distribution": self.noise if std > 0 else "none", "std": std}

    def parameter_shift(self, env: Any) -> Any:
        """The :class:`~torchrl_tg.evaluation.parameter_shift.ParameterShift` of this condition on ``env``."""
        from torchrl_tg.evaluation.parameter_shift import ParameterShift

        return ParameterShift(env, mass_scale=self.mass_scale, friction_scale=self.friction_scale,
                              damping_scale=self.damping_scale, gravity_scale=self.gravity_scale,
                              gear_scale=self.gear_scale)


@dataclass(frozen=True)
class AdversaryCondition:
    """A transition adversary trained for ``frames`` frames against the policy at KL ``kl_radius``
    around Gaussian velocity noise of std ``std`` (``None``: the run's training std), with the
    attacker's discount ``gamma``, GAE ``lmbda``, ``estimator`` and ``state_independent`` option of
    :class:`~torchrl_tg.evaluation.attack.AttackConfig`.

    The name carries every attacker setting that differs from the first attacker's (``gamma`` 0.99,
    ``lmbda`` 0.95, score estimator, state-dependent), so rows of different attackers never mix in a
    resumed ``episodes.csv``.

    Examples:
        >>> AdversaryCondition(0.1, 1000).name
        'adversary_kl0.1'
        >>> AdversaryCondition(0.1, 1000, gamma=1.0, lmbda=1.0, state_independent=True).name
        'adversary_kl0.1_g1_l1_si'
    """

    kl_radius: float
    frames: int
    std: float | None = None
    gamma: float = 0.99
    lmbda: float = 0.95
    estimator: str = "score"
    state_independent: bool = False
    kind = "adversary"

    @property
    def name(self) -> str:
        name = f"adversary_kl{_num(self.kl_radius)}" + ("" if self.std is None else f"_std{_num(self.std)}")
        if self.gamma != 0.99:
            name += f"_g{_num(self.gamma)}"
        if self.lmbda != 0.95:
            name += f"_l{_num(self.lmbda)}"
        if self.estimator != "score":
            name += "_" + self.estimator.replace("_", "")
        return name + ("_si" if self.state_independent else "")

    def columns(self) -> dict[str, Any]:
        return {"kl_radius": self.kl_radius}


Condition = NoiseCondition | ShiftCondition | AdversaryCondition


def attacker_variant(condition: str) -> str:
    """The attacker settings an adversary condition's name carries (``""`` for the first attacker's).

    Examples:
        >>> attacker_variant("adversary_kl0.1_std0.1_g1_l1_si"), attacker_variant("adversary_kl0.03")
        ('g1_l1_si', '')
    """
    parts = condition.split("_")[2:]  # after "adversary", "kl<r>"
    return "_".join(p for p in parts if not p.startswith("std"))


@dataclass
class EvaluationConfig:
    """What :func:`~torchrl_tg.evaluation.evaluate.evaluate` runs (every field a CLI option).

    Attributes:
        episodes: deterministic episodes per policy and condition (the thesis: 50).
        noise: velocity-noise distributions of the noise grid (``gaussian``, ``uniform``).
        stds: the noise grid's standard deviations (``>= 0``).
        mass_scales, friction_scales: the parameter-shift grid (their product; MuJoCo envs only,
            skipped with a note for others). Empty: no shift conditions.
        shift_noise, shift_std: the velocity noise every method runs the shift grid under
            (default Gaussian 0.01, the training std of the DR and TG runs, for all methods alike);
            ``shift_noise="training"``: each run's own training noise (the first grid's setting).
        damping_scales, gravity_scales, gear_scales: further shifts, each value one condition at
            the nominal mass and friction (joint damping, gravity, actuator gain), under the same
            noise as the grid.
        attack_kl: KL radii (nats per step, summed over velocity dims) of the worst-case adversary.
            Empty: no adversary conditions.
        attack_stds: the nominal noise std each attacker's KL ball is centred on (one attacker per
            radius and std); empty (default): the run's training std. A ball around the training
            std is small next to a strong-noise condition (``docs/results/evaluation/README.md``);
            centring it on that condition's std makes the two comparable.
        attack_frames: frames each attacker trains on (default 50,000).
        attack_beta: the attacker's initial ``beta`` (adapted towards the radius).
        attack_gamma, attack_lmbda: the attacker's discount and GAE lambda (default 1 and 1: it
            minimises the undiscounted episode return the evaluation reports, by Monte-Carlo
            returns with its critic as baseline). With ``gamma`` well below ``1 - 1/episode length``
            it is myopic (``docs/results/kl_budget/README.md``: on Hopper a 0.99 attacker slowed the
            policy and so kept it alive longer, *raising* its episode return).
        attack_estimator: ``score`` (default) or ``cell_sum``
            (:class:`~torchrl_tg.evaluation.attack.AttackConfig`).
        attack_state_independent: one kernel for every state, only the cells' logits trained
            (default: on Hopper it attacked at every radius with a third of the state-dependent
            network's frames, without overshooting: ``docs/results/kl_budget/README.md``).
        selection: ``final`` (``checkpoints/last.pt``) or ``cartpole_rule`` (the thesis's: the first
            kept checkpoint whose 100-episode training average reaches ``selection_threshold``,
            else the one with the best such average).
        selection_threshold: the rule's threshold (CartPole-v1: 500).
        seed: base of the evaluation seeds (each episode's seed depends on it, on the condition's
            name and on the episode index only, so every policy meets the same start states).
    """

    episodes: int = 50
    noise: list[str] = field(default_factory=lambda: ["gaussian", "uniform"])
    stds: list[float] = field(default_factory=lambda: [0.0, 0.01, 0.02, 0.05, 0.1])
    mass_scales: list[float] = field(default_factory=list)
    friction_scales: list[float] = field(default_factory=list)
    shift_noise: str = "gaussian"
    shift_std: float = 0.01
    damping_scales: list[float] = field(default_factory=list)
    gravity_scales: list[float] = field(default_factory=list)
    gear_scales: list[float] = field(default_factory=list)
    attack_kl: list[float] = field(default_factory=list)
    attack_stds: list[float] = field(default_factory=list)
    attack_frames: int = 50_000
    attack_beta: float = 0.05
    attack_gamma: float = 1.0
    attack_lmbda: float = 1.0
    attack_estimator: str = "score"
    attack_state_independent: bool = True
    selection: str = "final"
    selection_threshold: float = 500.0
    seed: int = 12345

    def __post_init__(self) -> None:
        if int(self.episodes) != self.episodes or self.episodes < 1:
            raise ValueError(f"episodes: must be an integer >= 1, got {self.episodes!r}")
        for d in self.noise:
            if d not in ("gaussian", "uniform"):
                raise ValueError(f"noise: unknown distribution {d!r}; expected 'gaussian' or 'uniform'")
        if self.shift_noise not in ("gaussian", "uniform", "training"):
            raise ValueError(f"shift_noise: expected 'gaussian', 'uniform' or 'training', got {self.shift_noise!r}")
        shift_std = float(self.shift_std)
        if not (math.isfinite(shift_std) and shift_std >= 0):
            raise ValueError(f"shift_std: must be finite and >= 0, got {self.shift_std!r}")
        self.shift_std = shift_std
        for name in ("stds", "mass_scales", "friction_scales", "attack_kl", "attack_stds", "damping_scales",
                     "gravity_scales", "gear_scales"):
            values = [float(v) for v in getattr(self, name)]
            low_ok = (lambda v: v >= 0) if name == "stds" else (lambda v: v > 0)
            bad = [v for v in values if not (math.isfinite(v) and low_ok(v))]
            if bad:
                bound = ">= 0" if name == "stds" else "> 0"
                raise ValueError(f"{name}: every value must be finite and {bound}, got {bad}")
            setattr(self, name, values)
        if bool(self.mass_scales) != bool(self.friction_scales):
            raise ValueError("mass_scales and friction_scales: give both (their product is the grid) or neither")
        if self.attack_kl and self.attack_frames < 1:
            raise ValueError(f"attack_frames: must be >= 1, got {self.attack_frames}")
        for name in ("attack_gamma", "attack_lmbda"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {v}")
            setattr(self, name, v)
        if self.attack_estimator not in ("score", "cell_sum"):
            raise ValueError(f"attack_estimator: expected 'score' or 'cell_sum', got {self.attack_estimator!r}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection: expected one of {SELECTIONS}, got {self.selection!r}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvaluationConfig:
        """From a plain mapping (e.g. a YAML file); an unknown key is named in the error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"evaluation config: unknown field(s) {unknown}; known: {sorted(known)}")
        return cls(**d)


EvaluationConfig.__init__ = strict_kwargs()(EvaluationConfig.__init__)


def make_conditions(cfg: EvaluationConfig) -> list[Condition]:
    """The grid: noise (distribution x std), then shifts (mass x friction), then attackers."""
    out: list[Condition] = []
    for d in cfg.noise:
        for s in cfg.stds:
            out.append(NoiseCondition(d, float(s)))
    noise = {} if cfg.shift_noise == "training" else {"noise": cfg.shift_noise, "std": cfg.shift_std}
    for m in cfg.mass_scales:
        for f in cfg.friction_scales:
            out.append(ShiftCondition(float(m), float(f), **noise))
    for field_name, values in (("damping_scale", cfg.damping_scales), ("gravity_scale", cfg.gravity_scales),
                               ("gear_scale", cfg.gear_scales)):
        for v in values:
            out.append(ShiftCondition(1.0, 1.0, **noise, **{field_name: float(v)}))
    for kl in cfg.attack_kl:
        for std in cfg.attack_stds or [None]:
            out.append(AdversaryCondition(float(kl), int(cfg.attack_frames), std, gamma=cfg.attack_gamma,
                                          lmbda=cfg.attack_lmbda, estimator=cfg.attack_estimator,
                                          state_independent=bool(cfg.attack_state_independent)))
    # std 0 is the same noiseless condition for both distributions: keep one
    seen, unique = set(), []
    for c in out:
        key = "noise_std0" if isinstance(c, NoiseCondition) and c.std == 0 else c.name
        if key not in seen:
            seen.add(key)
            unique.append(c)
    return unique


def episode_seed(base: int, condition: str, episode: int) -> int:
    """The seed of one evaluation episode: fixed by ``(base, condition name, episode)`` only.

    Examples:
        >>> from torchrl_tg.evaluation.conditions import episode_seed
        >>> episode_seed(0, "gaussian_std0.1", 3) == episode_seed(0, "gaussian_std0.1", 3)
        True
        >>> episode_seed(0, "gaussian_std0.1", 3) != episode_seed(0, "uniform_std0.1", 3)
        True
    """
    return int(base) + 1_000 * (zlib.crc32(condition.encode()) % 1_000_000) + int(episode)
