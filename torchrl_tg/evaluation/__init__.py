"""Robustness evaluation: conditions, parameter shifts, per-episode CSV, aggregation, figures.

``torchrl-tg-evaluate`` (:mod:`torchrl_tg.evaluation.cli`) runs it from the command line; see
docs/evaluation.md.
"""

from torchrl_tg.evaluation.conditions import (
    AdversaryCondition,
    EvaluationConfig,
    NoiseCondition,
    ShiftCondition,
    make_conditions,
)
from torchrl_tg.evaluation.evaluate import evaluate
from torchrl_tg.evaluation.parameter_shift import ParameterShift, model_parameters

__all__ = [
    "AdversaryCondition",
    "EvaluationConfig",
    "NoiseCondition",
    "ParameterShift",
    "ShiftCondition",
    "evaluate",
    "make_conditions",
    "model_parameters",
]
