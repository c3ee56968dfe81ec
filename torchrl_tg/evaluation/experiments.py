"""Which runs are one experiment, what each experiment is called, and which runs are one run twice.

An experiment is what a run's stored config defines, its seed and bookkeeping aside
(:func:`experiment_key`: every field but :data:`RUN_FIELDS`), trained for a number of frames. Its
agents (one run per seed) are the ones pooled in the evaluation's tables and figures:

- :func:`group_by_experiment`: items grouped by experiment key (the group evaluation's batches);
- :func:`experiment_labels`: the label of each run's experiment, the method's name
  (:func:`~torchrl_tg.evaluation.runs.run_label`) and, where that name covers several experiments
  in one env, what tells them apart: the adversary's size (``tg_ppo kl=0.1``, ``tg_ppo beta=1.0``),
  the frames trained (``frames=2048``: agents of different budgets are never pooled), any other
  config field that differs (``std=0.05``); with one warning per such name, naming the folders;
- :func:`repeated_runs`: runs that are one run twice (the same experiment, seed and weights: a
  copied run folder, a run folder and its checkpoint file, one folder under two spellings), so
  that it is evaluated once.

Examples:
    >>> from torchrl_tg.evaluation.experiments import experiment_key, experiment_labels
    >>> experiment_key({"seed": 0, "run_name": "a", "env": {"id": "Hopper-v5"}}) == experiment_key(
    ...     {"seed": 3, "run_name": "b", "env": {"id": "Hopper-v5"}})
    True
    >>> def tg(kl_target, seed=0):
    ...     return {"algo": {"name": "ppo"}, "env": {"id": "Hopper-v5"}, "seed": seed,
    ...             "adversary": {"name": "tg", "kl_target": kl_target, "kl_per_dim": False, "beta": 1.0}}
    >>> labels, warnings = experiment_labels([("a", tg(0.1), 2048), ("b", tg(0.1, seed=1), 2048),
    ...                                       ("c", tg(None), 2048)])
    >>> labels
    ['tg_ppo kl=0.1', 'tg_ppo kl=0.1', 'tg_ppo beta=1.0']
    >>> print(warnings[0])
    label 'tg_ppo' covers 2 experiments on Hopper-v5 (they differ in adversary.kl_target): 'tg_ppo kl=0.1' (a, b); 'tg_ppo beta=1.0' (c)
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_tg.evaluation.runs import LoadedRun, run_label
from torchrl_tg.training.checkpoint import PER_INVOCATION_FIELDS, config_leaves
from torchrl_tg.training.config import has_adversary

__all__ = ["RUN_FIELDS", "experiment_key", "experiment_labels", "group_by_experiment", "repeated_runs"]

#: config fields that differ between the runs of one experiment without changing what is evaluated
#: (the seed, names, where and how it trained, and the options of one invocation)
RUN_FIELDS = ("seed", "run_name", "logger", "device", "torch_threads", "num_seeds",
              *(f for f in PER_INVOCATION_FIELDS if "." not in f))
#: the budget field a label leaves out when the frames trained already tell the experiments apart
BUDGET_FIELD = "collector.total_frames"
#: the adversary's size in a label (``kl=...`` or ``beta=...``), its initial beta (named only beside
#: a KL budget: a fixed beta is the size) and the frames trained
SIZE, INITIAL_BETA, FRAMES = "adversary size", "adversary.initial_beta", "frames"


def _plain(cfg: Any) -> dict[str, Any]:
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)


def experiment_key(cfg: Any) -> str:
    """The experiment a run belongs to: its stored config without :data:`RUN_FIELDS`, as JSON."""
    d = _plain(cfg)
    return json.dumps({k: v for k, v in d.items() if k not in RUN_FIELDS}, sort_keys=True, default=str)


def group_by_experiment(items: Sequence[Any], cfg_of: Callable[[Any], Any]) -> list[list[Any]]:
    """``items`` grouped by :func:`experiment_key` of ``cfg_of(item)``, in order of first appearance."""
    groups: dict[str, list[Any]] = {}
    for item in items:
        groups.setdefault(experiment_key(cfg_of(item)), []).append(item)
    return list(groups.values())


def _text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)


def _leaves_of(cfg: Any) -> dict[str, Any]:
    """The dotted leaves of a run's experiment (its config without :data:`RUN_FIELDS`)."""
    return config_leaves({k: v for k, v in _plain(cfg).items() if k not in RUN_FIELDS})


def _fields(cfg: Any, frames: int) -> dict[str, Any]:
    """What a label may name of one run: its experiment's config leaves, the adversary's size in
    place of its KL budget and beta, and the frames trained."""
    leaves = _leaves_of(cfg)
    if has_adversary(_plain(cfg)):
        target = leaves.pop("adversary.kl_target", None)
        per_dim = leaves.pop("adversary.kl_per_dim", False)
        beta = leaves.pop("adversary.beta", None)  # with a KL budget, the dual ascent's initial value
        leaves[SIZE] = f"beta={_text(beta)}" if target is None else f"kl={_text(target)}{' per dim' if per_dim else ''}"
        leaves[INITIAL_BETA] = beta
    leaves[FRAMES] = int(frames)
    return leaves


def _differing(fields: Sequence[dict[str, Any]]) -> list[str]:
    """The keys whose values are not all equal (a missing key counts as a value), sorted, the
    adversary's size first and the frames last."""
    keys = sorted({k for f in fields for k in f} - {SIZE, FRAMES})
    return [k for k in (SIZE, *keys, FRAMES)
            if any(k in f for f in fields) and len({_text(f.get(k, "<unset>")) for f in fields}) > 1]


def _label(base: str, fields: dict[str, Any], shown: Sequence[str]) -> str:
    short = [k.rsplit(".", 1)[-1] for k in shown]
    fixed_beta = str(fields.get(SIZE, "")).startswith("beta=")
    parts = [fields[k] if k == SIZE else f"{name if short.count(name) == 1 else k}={_text(fields[k])}"
             for k, name in zip(shown, short) if k in fields and not (k == INITIAL_BETA and fixed_beta)]
    return " ".join([base, *parts])


def experiment_labels(runs: Sequence[tuple[str, Any, int]]) -> tuple[list[str], list[str]]:
    """The label of each run's experiment, and one warning per label that covers several.

    Args:
        runs: per run, ``(name, stored config, frames trained)``; the name (its folder) is what a
            warning cites.

    Returns:
        ``(labels, warnings)``: per run, :func:`~torchrl_tg.evaluation.runs.run_label` where that
        label is one experiment (one :func:`experiment_key` and one number of frames) in the run's
        env, else that label followed by what differs between the experiments it covers (see the
        module docstring; the budget ``collector.total_frames`` is left out where the frames
        trained tell the experiments apart); and, per such label and env, one line naming the
        differing config fields, and each experiment's label and folders.
    """
    keys = [(run_label(cfg), str(_plain(cfg)["env"]["id"]), experiment_key(cfg), int(frames))
            for _, cfg, frames in runs]
    labels = [k[0] for k in keys]
    warnings = []
    for base, env in dict.fromkeys(k[:2] for k in keys):
        members = [i for i, k in enumerate(keys) if k[:2] == (base, env)]
        experiments = list(dict.fromkeys(keys[i][2:] for i in members))
        if len(experiments) < 2:
            continue
        first = [next(i for i in members if keys[i][2:] == e) for e in experiments]
        fields = [_fields(runs[i][1], runs[i][2]) for i in first]
        shown = _differing(fields)
        if FRAMES in shown and BUDGET_FIELD in shown and (  # the budget follows from the frames trained
                len({(f[FRAMES], _text(f.get(BUDGET_FIELD))) for f in fields}) == len({f[FRAMES] for f in fields})):
            shown.remove(BUDGET_FIELD)
        named = {e: _label(base, f, shown) for e, f in zip(experiments, fields)}
        for i in members:
            labels[i] = named[keys[i][2:]]
        differ = _differing([_leaves_of(runs[i][1]) for i in first])
        differ += ["the frames trained"] * (len({e[1] for e in experiments}) > 1)
        groups = "; ".join(f"{named[e]!r} ({', '.join(runs[i][0] for i in members if keys[i][2:] == e)})"
                           for e in experiments)
        warnings.append(f"label {base!r} covers {len(experiments)} experiments on {env} (they differ in "
                        f"{', '.join(differ)}): {groups}")
    return labels, warnings


def repeated_runs(runs: Sequence[LoadedRun]) -> dict[int, int]:
    """The runs that repeat an earlier one: ``{index: index of the run it repeats}``.

    Two runs are one run twice when their experiment (:func:`experiment_key`), seed and weights
    (:attr:`~torchrl_tg.evaluation.runs.LoadedRun.digest`) are equal: a byte-identical copy of a run
    folder, a folder and its checkpoint file, one folder given under two spellings (a relative and an
    absolute path). Its episodes would be the same episodes twice, counted as two agents.
    """
    first: dict[tuple[str, int, str], int] = {}
    out = {}
    for i, run in enumerate(runs):
        key = (experiment_key(run.cfg), int(run.seed), run.digest)
        if key in first:
            out[i] = first[key]
        else:
            first[key] = i
    return out
