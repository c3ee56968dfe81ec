"""Physical parameter shifts: body masses and friction of a MuJoCo model scaled, then restored.

RARL (Pinto et al. 2017) and M2TD3 (Tanabe et al. 2022) test robust policies on a grid of
mass and friction multipliers of the nominal model (0.5-1.5x). :class:`ParameterShift` is a
context manager on a gymnasium MuJoCo env (or a TorchRL env wrapping one): on entry it reads the
nominal ``model.body_mass`` and ``model.geom_friction``, writes ``mass_scale x`` every body mass and
``friction_scale x`` every geom's sliding friction (column 0 of ``geom_friction``; torsional and
rolling friction are left alone), and on exit writes the nominal values back, exception or not.
Optional further parameters go through the same interface: ``damping_scale`` (every joint's
``model.dof_damping``), ``gravity_scale`` (``model.opt.gravity``) and ``gear_scale`` (every
actuator's gain, ``model.actuator_gear[:, 0]``); each is 1 (left alone) by default.
The values written are read back from the model (:func:`model_parameters`), so a test can check
that the simulator really runs with them.

Examples:
    >>> import gymnasium as gym
    >>> from torchrl_tg.evaluation.parameter_shift import ParameterShift, model_parameters
    >>> env = gym.make("Hopper-v5")
    >>> nominal = model_parameters(env)
    >>> with ParameterShift(env, mass_scale=1.5, friction_scale=0.5) as shift:
    ...     shifted = model_parameters(env)
    >>> bool((shifted["body_mass"] == 1.5 * nominal["body_mass"]).all())
    True
    >>> bool((shifted["friction"] == 0.5 * nominal["friction"]).all())
    True
    >>> bool((model_parameters(env)["body_mass"] == nominal["body_mass"]).all())  # restored
    True
    >>> env.close()
"""

from __future__ import annotations

from typing import Any

import numpy as np


def mujoco_model(env: Any) -> Any:
    """The ``mujoco.MjModel`` behind a gymnasium env or a TorchRL ``GymEnv``/``TransformedEnv``.

    Raises:
        ValueError: the env is not (or does not wrap) a gymnasium MuJoCo env, e.g. CartPole.
    """
    obj = env
    for _ in range(8):  # TransformedEnv -> GymEnv -> gymnasium wrappers
        if hasattr(obj, "base_env"):
            obj = obj.base_env
            continue
        if hasattr(obj, "_env"):
            obj = obj._env
            continue
        break
    unwrapped = getattr(obj, "unwrapped", obj)
    model = getattr(unwrapped, "model", None)
    if model is None or not hasattr(model, "body_mass") or not hasattr(model, "geom_friction"):
        name = getattr(getattr(unwrapped, "spec", None), "id", None) or type(unwrapped).__name__
        raise ValueError(
            f"parameter shift: {name} is not a MuJoCo env (no model.body_mass/geom_friction); "
            "mass and friction shifts apply to MuJoCo envs only"
        )
    return model


def model_parameters(env: Any) -> dict[str, np.ndarray]:
    """Copies of the model's ``body_mass`` and sliding ``friction`` (``geom_friction[:, 0]``)."""
    model = mujoco_model(env)
    return {"body_mass": np.array(model.body_mass, copy=True),
            "friction": np.array(model.geom_friction[:, 0], copy=True),
            "damping": np.array(model.dof_damping, copy=True),
            "gravity": np.array(model.opt.gravity, copy=True),
            "gear": np.array(model.actuator_gear[:, 0], copy=True)}


def _check_scale(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return value


class ParameterShift:
    """Scales a MuJoCo model's body masses and sliding friction inside a ``with`` block.

    Args:
        env: a gymnasium MuJoCo env or a TorchRL env wrapping one.

    Keyword Args:
        mass_scale: multiplier of every ``model.body_mass`` (``> 0``; 1 leaves them).
        friction_scale: multiplier of every ``model.geom_friction[:, 0]`` (``> 0``).
        damping_scale: multiplier of every ``model.dof_damping`` (``> 0``).
        gravity_scale: multiplier of ``model.opt.gravity`` (``> 0``).
        gear_scale: multiplier of every actuator's gain ``model.actuator_gear[:, 0]`` (``> 0``).

    Attributes:
        nominal: the values read on entry (restored on exit).
        applied: the values read back from the model after writing the shift.
    """

    def __init__(self, env: Any, *, mass_scale: float = 1.0, friction_scale: float = 1.0, damping_scale: float = 1.0,
                 gravity_scale: float = 1.0, gear_scale: float = 1.0) -> None:
        self.mass_scale = _check_scale("mass_scale", mass_scale)
        self.friction_scale = _check_scale("friction_scale", friction_scale)
        self.damping_scale = _check_scale("damping_scale", damping_scale)
        self.gravity_scale = _check_scale("gravity_scale", gravity_scale)
        self.gear_scale = _check_scale("gear_scale", gear_scale)
        self.model = mujoco_model(env)
        self.env = env
        self.nominal: dict[str, np.ndarray] | None = None
        self.applied: dict[str, np.ndarray] | None = None

    def __enter__(self) -> ParameterShift:
        m = self.model
        self.nominal = {"body_mass": np.array(m.body_mass, copy=True),
                        "geom_friction": np.array(m.geom_friction, copy=True),
                        "dof_damping": np.array(m.dof_damping, copy=True),
                        "gravity": np.array(m.opt.gravity, copy=True),
                        "actuator_gear": np.array(m.actuator_gear, copy=True)}
        m.body_mass[:] = self.nominal["body_mass"] * self.mass_scale
        m.geom_friction[:, 0] = self.nominal["geom_friction"][:, 0] * self.friction_scale
        m.dof_damping[:] = self.nominal["dof_damping"] * self.damping_scale
        m.opt.gravity[:] = self.nominal["gravity"] * self.gravity_scale
        m.actuator_gear[:, 0] = self.nominal["actuator_gear"][:, 0] * self.gear_scale
        self.applied = model_parameters(self.env)
        return self

    def __exit__(self, *exc: Any) -> None:
        assert self.nominal is not None
        self.model.body_mass[:] = self.nominal["body_mass"]
        self.model.geom_friction[:] = self.nominal["geom_friction"]
        self.model.dof_damping[:] = self.nominal["dof_damping"]
        self.model.opt.gravity[:] = self.nominal["gravity"]
        self.model.actuator_gear[:] = self.nominal["actuator_gear"]
