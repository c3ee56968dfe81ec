"""``torchrl-tg-evaluate``: trained runs -> per-episode CSV -> tables -> figures, in one command.

::

    torchrl-tg-evaluate multirun/2026-12-16/10-00-00 --out docs/results/eval \\
        --std 0 0.01 0.02 0.05 0.1 --noise gaussian uniform \\
        --mass 0.5 1 1.5 --friction 0.5 1 1.5 --attack-kl 0.003 0.01 0.03 --episodes 50
    python -m torchrl_tg.evaluation.cli RUN_DIR [RUN_DIR|CHECKPOINT ...] --out DIR

or ``--config FILE.yaml`` with the fields of
:class:`~torchrl_tg.evaluation.conditions.EvaluationConfig` (flags given on the command line win).
The runs of one experiment (same config, other seeds) are evaluated together where that applies
(noise and parameter-shift conditions: the same rows, faster); ``--per-policy`` evaluates each run on
its own. Writes into ``--out``: ``episodes.csv`` (resumed when present), ``cost.csv`` (wall time and
steps per evaluated block), ``problems.txt``, ``summary.csv``,
``poi.csv``, ``shift.csv``, ``summary.md`` and the figures (``figures/*.png|pdf``); with ``--wandb``,
each run's results also go into its training wandb run (offline, ``--out``/wandb). The library
functions behind it: :func:`~torchrl_tg.evaluation.evaluate.evaluate`,
:func:`~torchrl_tg.evaluation.aggregate.aggregate` and
:func:`~torchrl_tg.evaluation.figures.write_figures`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchrl_tg.evaluation.aggregate import aggregate, write_tables
from torchrl_tg.evaluation.conditions import SELECTIONS, EvaluationConfig
from torchrl_tg.evaluation.evaluate import evaluate
from torchrl_tg.evaluation.figures import write_figures

_FLAGS = {"episodes": "episodes", "noise": "noise", "std": "stds", "mass": "mass_scales",
          "friction": "friction_scales", "attack_kl": "attack_kl", "attack_std": "attack_stds", "attack_frames": "attack_frames",
          "attack_beta": "attack_beta", "attack_gamma": "attack_gamma", "attack_lmbda": "attack_lmbda",
          "attack_estimator": "attack_estimator", "attack_state_independent": "attack_state_independent",
          "selection": "selection", "threshold": "selection_threshold",
          "seed": "seed"}


def evaluate_and_report(paths: Sequence[str | Path], cfg: EvaluationConfig, *, out: str | Path,
                        reps: int = 2000, figures: bool = True, wandb: bool = False,
                        group: bool = True) -> dict[str, Any]:
    """:func:`evaluate`, then the tables and the figures from the whole CSV (resumed rows included).

    The report's ``warnings`` are the evaluation's (runs found twice, labels covering several
    experiments) and the figures' (groups a figure cannot draw), each also printed to stderr.

    ``group=False`` evaluates every run on its own (the per-policy path; the same rows, slower).

    With ``wandb=True`` each run trained with ``logger=wandb`` also gets its results in its own
    wandb run, offline (:func:`~torchrl_tg.evaluation.wandb_results.attach_results`; returned
    under ``"wandb"``, runs without a wandb run added to ``problems``).
    """
    result = evaluate(paths, cfg, out=out, group=group)
    tables = aggregate(result["rows"], reps=reps) if result["rows"] else {"summary": [], "poi": [], "shift": []}
    write_tables(tables, out)
    warnings = list(result["warnings"])

    def warn(line: str) -> None:
        warnings.append(line)
        print(f"warning: {line}", file=sys.stderr, flush=True)

    written = (write_figures(result["rows"], Path(out) / "figures", log=warn) if figures and result["rows"]
               else [])
    report = {**result, "warnings": warnings, "tables": tables, "figures": [str(p) for p in written]}
    if wandb and result["rows"]:
        from torchrl_tg.evaluation.wandb_results import attach_results

        report["wandb"] = attach_results(result["rows"], out=out, tables=tables, reps=reps)
        report["problems"] = [*result["problems"], *report["wandb"]["problems"]]
    return report


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="torchrl-tg-evaluate", description=__doc__.split("\n")[0])
    p.add_argument("paths", nargs="+", help="checkpoints (.pt), run folders or multirun folders")
    p.add_argument("--out", required=True, help="output folder (created; an episodes.csv there is resumed)")
    p.add_argument("--config", help="YAML file with EvaluationConfig fields")
    p.add_argument("--episodes", type=int, help="episodes per policy and condition (default 50)")
    p.add_argument("--noise", nargs="+", choices=["gaussian", "uniform"], help="noise distributions")
    p.add_argument("--std", type=float, nargs="*", help="noise stds (default 0 0.01 0.02 0.05 0.1)")
    p.add_argument("--mass", type=float, nargs="*", help="mass scales of the shift grid")
    p.add_argument("--friction", type=float, nargs="*", help="friction scales of the shift grid")
    p.add_argument("--attack-kl", type=float, nargs="*", help="KL radii of the worst-case adversary")
    p.add_argument("--attack-std", type=float, nargs="*",
                   help="nominal noise stds the attackers' KL balls are centred on (default: the training std)")
    p.add_argument("--attack-frames", type=int, help="frames each attacker trains on (default 50000)")
    p.add_argument("--attack-beta", type=float, help="attacker's initial beta (default 0.05)")
    p.add_argument("--attack-gamma", type=float, help="attacker's discount (default 1: the undiscounted return)")
    p.add_argument("--attack-lmbda", type=float, help="attacker's GAE lambda (default 1: Monte-Carlo returns)")
    p.add_argument("--attack-estimator", choices=["score", "cell_sum"], help="attacker's gradient (default score)")
    p.add_argument("--attack-state-independent", action=argparse.BooleanOptionalAction, default=None,
                   help="one attacker kernel for every state, only the cells' logits trained (default: on)")
    p.add_argument("--selection", choices=SELECTIONS, help="which checkpoint: final (default) or cartpole_rule")
    p.add_argument("--threshold", type=float, help="cartpole_rule threshold (default 500)")
    p.add_argument("--seed", type=int, help="base evaluation seed (default 12345)")
    p.add_argument("--per-policy", action="store_true",
                   help="evaluate every run on its own (default: the runs of one experiment together, "
                        "for noise and shift conditions; the same rows)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default 2000)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--wandb", action="store_true",
                   help="also write each run's results into its training wandb run (offline, under OUT/wandb)")
    a = p.parse_args(argv)
    fields: dict[str, Any] = {}
    try:
        if a.config:
            from omegaconf import OmegaConf

            fields.update(OmegaConf.to_container(OmegaConf.load(a.config), resolve=True))
        for flag, name in _FLAGS.items():
            if getattr(a, flag) is not None:
                fields[name] = getattr(a, flag)
        cfg = EvaluationConfig.from_dict(fields)
    except (ValueError, TypeError, OSError) as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    if a.wandb:
        import importlib.util

        if importlib.util.find_spec("wandb") is None:
            p.exit(2, f"{p.prog}: error: --wandb needs the wandb package (pip install wandb)\n")
    import torch

    torch.set_num_threads(1)
    try:
        report = evaluate_and_report(a.paths, cfg, out=a.out, reps=a.reps, figures=not a.no_figures,
                                     wandb=a.wandb, group=not a.per_policy)
    except ValueError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    print(f"{len(report['rows'])} episode rows in {report['csv']}; {len(report['problems'])} problem(s), "
          f"{len(report['warnings'])} warning(s)" + "".join(f"\n  {line}" for line in report["problems"])
          + "".join(f"\n  warning: {line}" for line in report["warnings"]), file=sys.stderr)
    if not report["rows"]:
        print(f"{p.prog}: error: nothing was evaluated (no run under {' '.join(a.paths)} gave an episode)",
              file=sys.stderr)
        return 1
    if "wandb" in report:
        w = report["wandb"]
        print(f"wandb: results attached to {len(w['attached'])} run(s), {len(w['groups'])} group evaluation "
              f"run(s), offline under {Path(a.out) / 'wandb'} (upload: wandb sync <dir>/offline-run-*)",
              file=sys.stderr)
    print((Path(a.out) / "summary.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
