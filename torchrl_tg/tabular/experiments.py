"""The thesis's FrozenLake experiments (section 5.1), reproduced with exact references.

Library use: :func:`run_experiment` returns an experiment's summary and tables (row dicts), and
writes them (CSV tables, a JSON summary and a PNG figure) only when given ``out``;
:func:`fixed_policy`, :func:`policy_change` and :func:`larger_maps` return the summary alone.

Command line (one experiment per command, writing into ``--out``; ``torchrl-tg-tabular`` is the
same program once the package is installed)::

    python -m torchrl_tg.tabular.experiments fixed-policy  --out docs/results/tabular
    python -m torchrl_tg.tabular.experiments policy-change --out docs/results/tabular
    python -m torchrl_tg.tabular.experiments larger-maps   --out docs/results/tabular

``--quick`` shrinks every budget (a smoke test, not a result).

- ``fixed-policy`` (5.1.2): the 2x2 lake, gamma = 1, the policy "down at 0, right at 2".
  Gradient descent (and ascent) on a softmax kernel with the KL weight ``beta`` that best matches
  the thesis's printed rows, with the exact transition gradient and with the sample-based
  estimator; both converge to the exact :func:`penalized_adversary`.
- ``policy-change`` (5.1.3): the 2x2 lake with gamma = 0.8 (down nominally optimal). Exact switch
  points of the robust-optimal action at state 0 in the radius and in ``beta``; alternating TG
  (Algorithm 1, sample-based; and with exact gradients) over a ``beta`` grid.
- ``larger-maps``: gymnasium's 4x4 and 8x8 maps (thesis slip and rewards), gamma = 0.9, the
  nominal optimal policy; the sample-based TG adversary's error against the exact penalised
  robust value as a function of the number of episodes.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .frozenlake import make_frozenlake
from .gradient import (
    discounted_occupancy,
    nominal_logits,
    policy_gradient,
    sample_episodes,
    sample_policy_gradient,
    sample_transition_gradient,
    transition_gradient,
    transition_objective,
)
from .policy_iteration import robust_policy_iteration
from .robust_values import penalized_adversary, penalized_policy_evaluation, policy_evaluation

LEFT, DOWN, RIGHT, UP = range(4)
THESIS_DESCENT = {"rows": [[0.21, 0.24, 0.55, 0.0], [0.26, 0.0, 0.21, 0.52]], "Q": [0.476, 0.815]}
THESIS_ASCENT = {"rows": [[0.2, 0.15, 0.65, 0.0], [0.15, 0.0, 0.17, 0.66]], "Q": [0.69, 0.93]}
PAIRS = ((0, DOWN), (2, RIGHT))


def _softmax(x: np.ndarray) -> np.ndarray:
    z = np.exp(x - x.max(-1, keepdims=True))
    return z / z.sum(-1, keepdims=True)


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _out_dir(out: str | Path) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _round(x, n=4):
    return np.round(np.asarray(x, dtype=float), n).tolist()


# ----------------------------------------------------------------------------- fixed policy
def _adversary_rows(lake, pi, beta, ascent):
    q = penalized_adversary(lake.P, lake.R, pi, 1.0, beta, lake.terminal, maximize=ascent)
    Q = policy_evaluation(q, lake.R, pi, 1.0, lake.terminal)
    return q, Q


def _fit_beta(lake, pi, target, ascent, betas):
    errs = []
    for b in betas:
        q, Q = _adversary_rows(lake, pi, b, ascent)
        rows = np.array([q[s, a] for s, a in PAIRS])
        errs.append((np.abs(rows - np.array(target["rows"])).max(), np.abs([Q[s, a] for s, a in PAIRS] - np.array(target["Q"])).max()))
    errs = np.array(errs)
    i_rows, i_q = int(errs[:, 0].argmin()), int(errs[:, 1].argmin())
    return errs, i_rows, i_q


def fixed_policy(out: str | Path | None = None, *, quick: bool = False, seed: int = 0) -> dict:
    """Section 5.1.2: gradient descent/ascent with the transition gradient on the 2x2 lake.

    Returns the summary (``fixed_policy.json``); with ``out``, writes it there with
    ``fixed_policy_curves.csv``, ``fixed_policy_beta_fit.csv`` and ``fixed_policy.png``.
    """
    return run_experiment("fixed-policy", out=out, quick=quick, seed=seed)["summary"]


def _fixed_policy(*, quick: bool, seed: int) -> tuple[dict, dict[str, list[dict]]]:
    lake = make_frozenlake("2x2")
    pi = lake.deterministic_policy({0: DOWN, 2: RIGHT})
    mu = lake.initial_distribution
    betas = np.round(np.exp(np.linspace(np.log(0.2), np.log(20.0), 201)), 4)
    summary: dict = {"setting": "2x2 SH/FG lake, gamma = 1, no step limit, policy down at 0 / right at 2"}
    Qn = policy_evaluation(lake.P, lake.R, pi, 1.0, lake.terminal)
    summary["nominal"] = {"rows": [_round(lake.P[s, a]) for s, a in PAIRS], "Q": _round([Qn[s, a] for s, a in PAIRS])}
    fit_rows = []
    iters = 20 if quick else 300
    n_episodes = 100 if quick else 1000
    lr = 1.0
    gen = torch.Generator().manual_seed(seed)
    curves = []
    for name, target, ascent in (("descent", THESIS_DESCENT, False), ("ascent", THESIS_ASCENT, True)):
        errs, i_rows, i_q = _fit_beta(lake, pi, target, ascent, betas)
        for b, (er, eq) in zip(betas, errs, strict=True):
            fit_rows.append({"direction": name, "beta": float(b), "max_row_err": float(er), "max_Q_err": float(eq)})
        beta = float(betas[i_rows])
        q_star, Q_star = _adversary_rows(lake, pi, beta, ascent)
        # ascent on Q - beta KL  ==  descent on Q_{-R} + beta KL
        R = -lake.R if ascent else lake.R
        res: dict = {
            "thesis": target,
            "best_beta_rows": beta,
            "best_beta_rows_max_err": float(errs[i_rows, 0]),
            "best_beta_Q": float(betas[i_q]),
            "best_beta_Q_max_err": float(errs[i_q, 1]),
            "exact_adversary": {"rows": [_round(q_star[s, a]) for s, a in PAIRS], "Q": _round([Q_star[s, a] for s, a in PAIRS])},
        }
        for method in ("exact", "sampled"):
            logits = nominal_logits(lake.P)
            t0 = time.perf_counter()
            for it in range(iters + 1):
                q = _softmax(logits)
                Q = policy_evaluation(q, lake.R, pi, 1.0, lake.terminal)
                row_err = max(np.abs(q[s, a] - q_star[s, a]).max() for s, a in PAIRS)
                curves.append({"direction": name, "method": method, "iteration": it, "Q0_down": Q[0, DOWN],
                               "Q2_right": Q[2, RIGHT], "max_row_diff_to_exact": row_err})
                if it == iters:
                    break
                if method == "exact":
                    grad = transition_gradient(logits, R, pi, 1.0, mu, beta, lake.terminal, nominal=lake.P)
                else:
                    ep = sample_episodes(lake.P, R, pi, mu, num_episodes=n_episodes, max_steps=100,
                                         terminal=lake.terminal, generator=gen)
                    grad = sample_transition_gradient(logits, lake.P, ep, 1.0, beta)
                logits = logits - lr * grad
            res[method] = {
                "rows": [_round(q[s, a]) for s, a in PAIRS],
                "Q": _round([Q[s, a] for s, a in PAIRS]),
                "max_row_diff_to_exact": float(row_err),
                "max_Q_diff_to_exact": float(max(abs(Q[s, a] - Q_star[s, a]) for s, a in PAIRS)),
                "iterations": iters,
                "episodes_per_iteration": n_episodes if method == "sampled" else None,
                "seconds": round(time.perf_counter() - t0, 2),
            }
        summary[name] = res
    # the penalised adversary never moves the self-loop mass of a visited pair (see docs)
    summary["note"] = ("q*(s|s,a) = p(s|s,a) for the self-loops of both visited pairs at every beta, "
                       "since Q(s,a) = V(s) there; the thesis's 0.21 (row 0) cannot come from this objective")
    return summary, {"fixed_policy_curves": curves, "fixed_policy_beta_fit": fit_rows}


def _plot_fixed_policy(path: Path, tables: dict[str, list[dict]], summary: dict) -> None:
    curves = tables["fixed_policy_curves"]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, name in zip(axes, ("descent", "ascent"), strict=True):
        for key, color in (("Q0_down", "C0"), ("Q2_right", "C1")):
            for method, style in (("exact", "-"), ("sampled", ":")):
                pts = [c for c in curves if c["direction"] == name and c["method"] == method]
                ax.plot([c["iteration"] for c in pts], [c[key] for c in pts], style, color=color,
                        label=f"{key} ({method} TG)")
        ex = summary[name]["exact_adversary"]["Q"]
        th = summary[name]["thesis"]["Q"]
        for v, color in zip(ex, ("C0", "C1"), strict=True):
            ax.axhline(v, color=color, lw=0.8, ls="--")
        for v, color in zip(th, ("C0", "C1"), strict=True):
            ax.axhline(v, color=color, lw=0.8, ls="-.", alpha=0.5)
        ax.set_title(f"{name}, beta = {summary[name]['best_beta_rows']:.3g} (-- exact, -. thesis)")
        ax.set_xlabel("iteration")
        ax.set_ylabel("Q under the learned kernel")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- policy change
def _start_action(lake, gamma, **kw) -> int:
    pi, _ = robust_policy_iteration(lake.P, lake.R, gamma, terminal=lake.terminal, **kw)
    return int(pi[0].argmax())


def _switch_point(f, lo: float, hi: float, n: int = 40, log: bool = True) -> float:
    """Bisection for the parameter where ``f`` (True below) changes value."""
    flo = f(lo)
    if f(hi) == flo:
        return float("nan")
    for _ in range(n):
        mid = float(np.sqrt(lo * hi)) if log else 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) == flo else (lo, mid)
    return 0.5 * (lo + hi)


def _alternating_tg(lake, gamma, beta, *, sampled, iters, n_episodes, adv_steps, lr_adv, lr_pi, gen, horizon):
    """Algorithm 1: adversary descent then policy ascent, both on the penalised objective."""
    mu = lake.initial_distribution
    w = np.zeros((lake.n_states, lake.n_actions))
    theta = nominal_logits(lake.P)
    for _ in range(iters):
        pi = _softmax(w)
        for _ in range(adv_steps):
            if sampled:
                ep = sample_episodes(lake.P, lake.R, pi, mu, num_episodes=n_episodes, max_steps=horizon,
                                     terminal=lake.terminal, generator=gen)
                theta = theta - lr_adv * sample_transition_gradient(theta, lake.P, ep, gamma, beta)
            else:
                theta = theta - lr_adv * transition_gradient(theta, lake.R, pi, gamma, mu, beta, lake.terminal, nominal=lake.P)
        if sampled:
            ep = sample_episodes(lake.P, lake.R, pi, mu, num_episodes=n_episodes, max_steps=horizon,
                                 terminal=lake.terminal, generator=gen)
            w = w + lr_pi * sample_policy_gradient(w, theta, lake.P, ep, gamma, beta)
        else:
            w = w + lr_pi * policy_gradient(w, theta, lake.R, gamma, mu, beta, lake.terminal, nominal=lake.P)
    return _softmax(w), theta


def policy_change(out: str | Path | None = None, *, quick: bool = False, seed: int = 0,
                  gamma: float = 0.8) -> dict:
    """Section 5.1.3: where the robust-optimal action at state 0 switches from down to left.

    Returns the summary (``policy_change.json``); with ``out``, writes it there with
    ``policy_change.csv`` and ``policy_change.png``.
    """
    return run_experiment("policy-change", out=out, quick=quick, seed=seed, gamma=gamma)["summary"]


def _policy_change(*, quick: bool, seed: int, gamma: float = 0.8) -> tuple[dict, dict[str, list[dict]]]:
    lake = make_frozenlake("2x2")
    n_bisect = 10 if quick else 40

    def _switch(f, lo, hi):
        return _switch_point(f, lo, hi, n=n_bisect)

    summary: dict = {"setting": f"2x2 SH/FG lake, gamma = {gamma}, no step limit"}
    summary["nominal_action_at_0"] = ["left", "down", "right", "up"][_start_action(lake, gamma, radius=0.0)]
    radius_switch = _switch(lambda r: _start_action(lake, gamma, radius=r), 1e-4, 1.0)
    beta_switch = _switch(lambda b: _start_action(lake, gamma, beta=b), 0.05, 50.0)
    summary["radius_switch"] = radius_switch
    summary["beta_switch"] = beta_switch
    # neighbouring settings (gamma 0.7 / 0.9, a 4-step limit), for the docs
    other = {}
    for g in (0.7, 0.8, 0.9):
        other[f"gamma={g}"] = {
            "nominal": ["left", "down", "right", "up"][_start_action(lake, g, radius=0.0)],
            "radius_switch": _switch(lambda r, g=g: _start_action(lake, g, radius=r), 1e-4, 1.0),
            "beta_switch": _switch(lambda b, g=g: _start_action(lake, g, beta=b), 0.05, 50.0),
        }
    lk4 = make_frozenlake("2x2", step_limit=4)
    pi4, Q4 = robust_policy_iteration(lk4.P, lk4.R, 1.0, radius=0.0, terminal=lk4.terminal)
    other["step_limit=4, gamma=1"] = {
        "nominal_Q_start": {"left": float(Q4[0, LEFT]), "down": float(Q4[0, DOWN])},
        "radius_switch": _switch(lambda r: _start_action(lk4, 1.0, radius=r), 1e-4, 1.0),
        "beta_switch": _switch(lambda b: _start_action(lk4, 1.0, beta=b), 0.05, 50.0),
    }
    summary["other_settings"] = other

    radii = np.round(np.exp(np.linspace(np.log(1e-3), np.log(0.5), 25)), 5)
    betas = np.round(np.exp(np.linspace(np.log(0.3), np.log(30.0), 3 if quick else 13)), 4)
    rows = []
    for r in radii:
        a = _start_action(lake, gamma, radius=float(r))
        rows.append({"sweep": "radius", "value": float(r), "method": "exact_robust_PI",
                     "p_left": float(a == LEFT), "p_down": float(a == DOWN)})
    gen = torch.Generator().manual_seed(seed)
    iters = 15 if quick else 250
    n_ep = 50 if quick else 400
    for b in betas:
        a = _start_action(lake, gamma, beta=float(b))
        rows.append({"sweep": "beta", "value": float(b), "method": "exact_robust_PI",
                     "p_left": float(a == LEFT), "p_down": float(a == DOWN)})
        for sampled in (False, True):
            pi, _ = _alternating_tg(lake, gamma, float(b), sampled=sampled, iters=iters, n_episodes=n_ep,
                                    adv_steps=3, lr_adv=1.0, lr_pi=20.0, gen=gen, horizon=40)
            rows.append({"sweep": "beta", "value": float(b), "method": "TG_sampled" if sampled else "TG_exact_gradients",
                         "p_left": float(pi[0, LEFT]), "p_down": float(pi[0, DOWN])})
    exact_by_beta = {r["value"]: r["p_left"] > r["p_down"] for r in rows if r["sweep"] == "beta" and r["method"] == "exact_robust_PI"}
    for method in ("TG_exact_gradients", "TG_sampled"):
        pts = [r for r in rows if r["method"] == method]
        left = [r["value"] for r in pts if r["p_left"] >= r["p_down"]]
        down = [r["value"] for r in pts if r["p_left"] < r["p_down"]]
        summary[method] = {
            "switch_bracket_beta": [max(left) if left else float("nan"), min(down) if down else float("nan")],
            "agrees_with_exact": f"{sum((r['p_left'] > r['p_down']) == exact_by_beta[r['value']] for r in pts)}/{len(pts)}",
            "p_left_at_0": {str(r["value"]): round(r["p_left"], 3) for r in pts},
        }
    summary["tg_budget"] = {"iterations": iters, "episodes_per_step": n_ep, "adversary_steps": 3,
                            "lr_adversary": 1.0, "lr_policy": 20.0, "horizon": 40}
    return summary, {"policy_change": rows}


def _plot_policy_change(path: Path, tables: dict[str, list[dict]], summary: dict) -> None:
    rows = tables["policy_change"]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    rad = [r for r in rows if r["sweep"] == "radius"]
    axes[0].step([r["value"] for r in rad], [r["p_left"] for r in rad], where="mid", label="left (exact)")
    axes[0].step([r["value"] for r in rad], [r["p_down"] for r in rad], where="mid", label="down (exact)")
    axes[0].axvline(summary["radius_switch"], color="k", ls=":", lw=0.8)
    axes[0].set_xscale("log")
    axes[0].set_xlabel("KL radius")
    axes[0].set_ylabel("pi(a | state 0)")
    axes[0].set_title(f"robust PI, switch at radius {summary['radius_switch']:.4f}")
    axes[0].legend(fontsize=8)
    for method, style in (("exact_robust_PI", "-"), ("TG_exact_gradients", "s--"), ("TG_sampled", "o:")):
        pts = [r for r in rows if r["sweep"] == "beta" and r["method"] == method]
        xs = [r["value"] for r in pts]
        if method == "exact_robust_PI":
            axes[1].step(xs, [r["p_left"] for r in pts], where="mid", color="C0", label="left (exact)")
            axes[1].step(xs, [r["p_down"] for r in pts], where="mid", color="C1", label="down (exact)")
        else:
            axes[1].plot(xs, [r["p_left"] for r in pts], style, color="C0", ms=4, label=f"left ({method})")
            axes[1].plot(xs, [r["p_down"] for r in pts], style, color="C1", ms=4, label=f"down ({method})")
    axes[1].axvline(summary["beta_switch"], color="k", ls=":", lw=0.8)
    axes[1].set_xscale("log")
    axes[1].set_xlabel("KL penalty beta (small: strong adversary)")
    axes[1].set_title(f"penalised, switch at beta {summary['beta_switch']:.3f}")
    axes[1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- larger maps
def larger_maps(out: str | Path | None = None, *, quick: bool = False, seed: int = 0, gamma: float = 0.9,
                beta: float = 1.0) -> dict:
    """Sample-based TG adversary vs the exact penalised robust value on the 4x4 and 8x8 maps.

    Returns the summary (``larger_maps.json``); with ``out``, writes it there with
    ``larger_maps.csv`` and ``larger_maps.png``.
    """
    return run_experiment("larger-maps", out=out, quick=quick, seed=seed, gamma=gamma, beta=beta)["summary"]


def _larger_maps(*, quick: bool, seed: int, gamma: float = 0.9,
                 beta: float = 1.0) -> tuple[dict, dict[str, list[dict]]]:
    summary: dict = {"setting": f"gymnasium 4x4 / 8x8 maps, slip 0.6/0.2/0.2, +1 goal, -0.3 hole, gamma = {gamma}, beta = {beta}"}
    rows = []
    gen = torch.Generator().manual_seed(seed)
    iters = 10 if quick else 300
    n_ep = 50 if quick else 200
    horizon = 40 if quick else 100
    for name in ("4x4", "8x8"):
        lake = make_frozenlake(name)
        mu = lake.initial_distribution
        pi, _ = robust_policy_iteration(lake.P, lake.R, gamma, radius=0.0, terminal=lake.terminal)
        Q_star = penalized_policy_evaluation(lake.P, lake.R, pi, gamma, beta, lake.terminal)
        J_star = float(Q_star[0] @ pi[0])
        J_nom = float(policy_evaluation(lake.P, lake.R, pi, gamma, lake.terminal)[0] @ pi[0])
        q_star = penalized_adversary(lake.P, lake.R, pi, gamma, beta, lake.terminal)
        eta = discounted_occupancy(q_star, pi, gamma, mu, lake.terminal)
        visited = eta > 1e-2
        theta = nominal_logits(lake.P)
        t0 = time.perf_counter()
        for it in range(iters + 1):
            if it % max(1, iters // 15) == 0 or it == iters:
                J = float(transition_objective(theta, lake.R, pi, gamma, mu, beta, lake.terminal, nominal=lake.P))
                q = _softmax(theta)
                with np.errstate(divide="ignore", invalid="ignore"):
                    shaped = lake.R + beta * np.where(q > 0, np.log(q / lake.P), 0.0)
                Q = policy_evaluation(q, shaped, pi, gamma, lake.terminal)
                rows.append({"map": name, "episodes": it * n_ep, "J_learned": J, "J_exact": J_star,
                             "abs_err_J": abs(J - J_star), "rel_err_J": abs(J - J_star) / abs(J_nom - J_star),
                             "max_abs_err_Q_visited": float(np.abs(Q - Q_star)[visited].max()),
                             "max_row_diff_visited": float(np.abs(q - q_star).max(-1)[visited].max())})
            if it == iters:
                break
            ep = sample_episodes(lake.P, lake.R, pi, mu, num_episodes=n_ep, max_steps=horizon,
                                 terminal=lake.terminal, generator=gen)
            lr = 2.0 / np.sqrt(1.0 + it / 50.0)
            theta = theta - lr * sample_transition_gradient(theta, lake.P, ep, gamma, beta)
        last = rows[-1]
        summary[name] = {"J_nominal": J_nom, "J_exact_penalized": J_star, "J_learned": last["J_learned"],
                         "rel_err_J_final": last["rel_err_J"], "max_abs_err_Q_visited_final": last["max_abs_err_Q_visited"],
                         "episodes": last["episodes"], "seconds": round(time.perf_counter() - t0, 1)}
    return summary, {"larger_maps": rows}


def _plot_larger_maps(path: Path, tables: dict[str, list[dict]], summary: dict) -> None:
    rows = tables["larger_maps"]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, color in (("4x4", "C0"), ("8x8", "C1")):
        pts = [r for r in rows if r["map"] == name]
        axes[0].plot([r["episodes"] for r in pts], [r["rel_err_J"] for r in pts], "o-", color=color, ms=3, label=name)
        axes[1].plot([r["episodes"] for r in pts], [r["max_abs_err_Q_visited"] for r in pts], "o-", color=color, ms=3, label=name)
    axes[0].set_ylabel("|J_learned - J*| / |J_nominal - J*|")
    axes[1].set_ylabel("max |Q_learned - Q*| over visited (s, a)")
    for ax in axes:
        ax.set_xlabel("episodes (nominal kernel)")
        ax.set_yscale("log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: experiment name -> (computation, file stem of its JSON and PNG, figure).
_EXPERIMENTS = {
    "fixed-policy": (_fixed_policy, "fixed_policy", _plot_fixed_policy),
    "policy-change": (_policy_change, "policy_change", _plot_policy_change),
    "larger-maps": (_larger_maps, "larger_maps", _plot_larger_maps),
}
#: the experiments' public functions, by command-line name.
EXPERIMENTS = {"fixed-policy": fixed_policy, "policy-change": policy_change, "larger-maps": larger_maps}


def run_experiment(name: str, *, out: str | Path | None = None, quick: bool = False, seed: int = 0,
                   **settings: float) -> dict[str, Any]:
    """Runs one experiment and returns its summary and tables; writes them only if ``out`` is given.

    Args:
        name: ``"fixed-policy"``, ``"policy-change"`` or ``"larger-maps"``.

    Keyword Args:
        out: if given, a folder (created) that receives ``<table>.csv`` for each table,
            ``<stem>.json`` (the summary) and ``<stem>.png``.
        quick: tiny budgets (a smoke test, not a result).
        seed: seed of the sample-based estimators' generator.
        **settings: the experiment's own settings (``gamma`` for ``policy-change``; ``gamma`` and
            ``beta`` for ``larger-maps``).

    Returns:
        ``{"name", "summary", "tables"}``: the summary dict (what ``<stem>.json`` holds) and
        ``{table name: list of row dicts}`` (what each ``<table>.csv`` holds).

    Raises:
        ValueError: an unknown experiment name.

    Examples:
        >>> from torchrl_tg.tabular.experiments import run_experiment
        >>> res = run_experiment("larger-maps", quick=True)  # no files written
        >>> sorted(res["tables"]), res["summary"]["4x4"]["episodes"]
        (['larger_maps'], 500)
    """
    if name not in _EXPERIMENTS:
        raise ValueError(f"experiment: unknown name {name!r}; expected one of {sorted(_EXPERIMENTS)}")
    compute, stem, plot = _EXPERIMENTS[name]
    summary, tables = compute(quick=quick, seed=seed, **settings)
    if out is not None:
        out = _out_dir(out)
        for table, rows in tables.items():
            _write_csv(out / f"{table}.csv", rows)
        (out / f"{stem}.json").write_text(json.dumps(summary, indent=2))
        plot(out / f"{stem}.png", tables, summary)
    return {"name": name, "summary": summary, "tables": tables}


def main(argv: list[str] | None = None) -> int:
    """``torchrl-tg-tabular``: parses the arguments and calls :func:`run_experiment`."""
    parser = argparse.ArgumentParser(prog="torchrl-tg-tabular", description=__doc__.splitlines()[0])
    parser.add_argument("experiment", choices=sorted(_EXPERIMENTS))
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="tiny budgets (smoke test)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    result = run_experiment(args.experiment, out=args.out, quick=args.quick, seed=args.seed)
    print(json.dumps(result["summary"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
