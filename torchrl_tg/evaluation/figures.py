"""Figures of an evaluation (matplotlib, each written as PNG and PDF).

- ``curves_<env>``: training curves, the mean across seeds of the deterministic evaluation return
  (and of the training episodes' return) over training frames (read from each run's CSV log) with
  a +-1 standard-error band; frames in k/M. A group whose runs share no frames is drawn run by run
  (:func:`draw_curves`), and a group no run of which logged a curve is named in a warning.
- ``boxes_<env>``: box plots of episode returns per algorithm under the weak and the strong
  Gaussian noise (thesis Figure 5.9; defaults std 0.01 and 0.1).
- ``noise_<env>``: return vs evaluation noise std, one line per algorithm and distribution, mean
  across agents +- SE (thesis Figures 5.4-5.5).
- ``attack_<env>``: return vs the attacker's KL radius (mean across agents +- SE).
- ``shift_<env>_<algorithm>``: heat map of the mean return over the mass x friction grid.

Each figure is written only when the rows hold its data; :func:`write_figures` returns the paths.
"""

from __future__ import annotations

import math
import re
import sys
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_tg.run_folder import RunFolder
from torchrl_tg.stats import sample_stats

#: the evaluation figures' font sizes (matplotlib rcParams, set by :func:`write_figures`' figures)
STYLE = {"font.size": 10, "axes.titlesize": 11, "legend.fontsize": 8}


def pyplot(style: dict[str, Any] | None = None) -> Any:
    """``matplotlib.pyplot`` on the non-interactive ``Agg`` backend (imported on first use), with
    the rcParams ``style`` (e.g. :data:`STYLE`) applied when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if style:
        plt.rcParams.update(style)
    return plt


def _plt():
    return pyplot(STYLE)


def frames_formatter(x: float, _pos: Any = None) -> str:
    """``2.5M``, ``500k``, ``0``: axis labels for frame counts.

    Examples:
        >>> from torchrl_tg.evaluation.figures import frames_formatter
        >>> frames_formatter(2_500_000), frames_formatter(500_000), frames_formatter(0), frames_formatter(256)
        ('2.5M', '500k', '0', '256')
    """
    x = float(x)
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s)


def save_figure(fig: Any, *paths: str | Path, dpi: int = 120) -> list[Path]:
    """Lays out ``fig``, saves it to each of ``paths`` and closes it; returns the paths.

    A PDF gets no creation date, so the same results redraw to the same bytes.
    """
    fig.tight_layout()
    for p in map(Path, paths):
        fig.savefig(p, dpi=dpi, metadata={"CreationDate": None} if p.suffix == ".pdf" else None)
    pyplot().close(fig)
    return [Path(p) for p in paths]


def _save(fig: Any, out: Path, stem: str) -> list[Path]:
    return save_figure(fig, out / f"{stem}.png", out / f"{stem}.pdf", dpi=130)


def run_curve(run: str | Path, key: str = "eval/return_mean") -> list[tuple[int, float]]:
    """``(frames, key)`` points of a run's CSV log (``eval/return_mean`` by default, or e.g.
    ``train/episode_return``), else, for the evaluation return, of its local wandb files
    (``logger=wandb``), else empty."""
    files = sorted(RunFolder(run).logs.glob(f"*/scalars/{key}.csv"))
    if not files:
        if key != "eval/return_mean":
            return []
        from torchrl_tg.evaluation.wandb_results import wandb_history

        return wandb_history(run, "eval/return_mean", "eval/step")
    pts = []
    for line in files[0].read_text().splitlines():
        if line.strip():
            s, v = line.split(",")[:2]
            pts.append((int(float(s)), float(v)))
    return pts


def _mean_se(values: Sequence[float]) -> tuple[float, float]:
    s = sample_stats(values)
    return s.mean, (0.0 if math.isnan(s.sem) else s.sem)


#: the curves' panels: the deterministic evaluations along training, and the training episodes'
#: returns (sampled actions; what the thesis's CartPole figures and its selection rule read)
CURVE_PANELS = (("eval/return_mean", "evaluation return (deterministic)"),
                ("train/episode_return", "training episode return (sampled actions)"))


def common_grid(curves: Sequence[Mapping[float, float]], points: int = 200) -> tuple[list[float], list[tuple]]:
    """Frames and each seed's values there, for a mean across seeds.

    Where every seed logged at the same frames (evaluations; training returns of runs whose every
    batch ends an episode) those frames are used. Otherwise (e.g. CartPole AC on 64-frame batches:
    a batch logs a training return only when an episode ends in it, at different frames per seed)
    each seed's latest value at or before each of ``points`` frames spanning the seeds' common
    range is used.

    Examples:
        >>> from torchrl_tg.evaluation.figures import common_grid
        >>> common_grid([{0: 1.0, 10: 2.0}, {0: 3.0, 10: 4.0}])
        ([0, 10], [(1.0, 3.0), (2.0, 4.0)])
        >>> xs, v = common_grid([{0: 1.0, 4: 2.0, 10: 3.0}, {2: 5.0, 8: 6.0}], points=3)
        >>> xs, v
        ([2.0, 5.0, 8.0], [(1.0, 5.0), (2.0, 5.0), (2.0, 6.0)])
    """
    if not curves:
        return [], []
    sets = [set(c) for c in curves]
    common = sorted(set.intersection(*sets))
    if all(len(x) == len(common) for x in sets):
        return common, [tuple(c[x] for c in curves) for x in common]
    lo, hi = max(min(c) for c in curves), min(max(c) for c in curves)
    if hi < lo:
        return [], []
    grid = np.linspace(lo, hi, points)
    held = []
    for c in curves:
        xs = np.array(sorted(c), dtype=float)
        ys = np.array([c[x] for x in sorted(c)], dtype=float)
        held.append(ys[np.searchsorted(xs, grid, side="right") - 1])
    return [float(x) for x in grid], [tuple(float(h[i]) for h in held) for i in range(len(grid))]


def draw_curves(ax: Any, label: str, curves: Sequence[Mapping[float, float]]) -> None:
    """Draws one group's runs' curves on ``ax`` under one legend entry ``label``.

    Where the runs share a range of frames (:func:`common_grid`: their logged frames, or at least two
    points of their common range), the mean across them with a +-1 SE band; where they do not
    (runs of different frames, e.g. one logged up to 2k frames, another from 4k on), each run on its
    own in the group's colour, so that no group is lost to an empty mean and no legend entry is left
    with nothing drawn. A curve of one or two points (an evaluation only at the end) is drawn as
    markers.
    """
    n = len(curves)
    xs, values = common_grid(curves)
    if len(set(xs)) > 1 or (xs and all(set(c) == set(xs) for c in curves)):
        stats = [_mean_se(list(v)) for v in values]
        m, se = np.array([m for m, _ in stats]), np.array([e for _, e in stats])
        (line,) = ax.plot(xs, m, marker="o" if len(xs) < 3 else None, label=f"{label} ({n} seed{'' if n == 1 else 's'})")
        ax.fill_between(xs, m - se, m + se, alpha=0.25, color=line.get_color())
        return
    color = None
    for k, c in enumerate(curves):
        fx = sorted(c)
        (line,) = ax.plot(fx, [c[x] for x in fx], marker="o" if len(fx) < 3 else None, color=color,
                          label=f"{label} ({n} runs, each drawn: no frames in common)" if k == 0 else None)
        color = line.get_color()


def curves_figure(rows: Sequence[Mapping[str, Any]], out: Path, log: Callable[[str], None]) -> list[Path]:
    """``curves_<env>``: per panel (:data:`CURVE_PANELS`) and group (env, ``algorithm``) the runs'
    curves (:func:`draw_curves`). A panel is drawn when some group's runs logged its metric; ``log``
    gets one line per drawn panel naming the groups missing from it (no run of theirs logged it),
    and one per env where no panel could be drawn at all."""
    runs: dict[tuple[str, str], set[str]] = defaultdict(set)
    for r in rows:
        if r.get("selection") != "checkpoint":
            runs[(r["env"], r["algorithm"])].add(r["run"])
    written = []
    for env in sorted({e for e, _ in runs}):
        panels = []  # (ylabel, [(label, curves)])
        for key, ylabel in CURVE_PANELS:
            groups, missing = [], []
            for (e, alg), dirs in sorted(runs.items()):
                if e != env:
                    continue
                curves = [c for c in (dict(run_curve(d, key)) for d in sorted(dirs)) if c]
                if curves:
                    groups.append((alg, curves))
                else:
                    missing.append(f"{alg!r} ({', '.join(sorted(dirs))})")
            if groups:
                panels.append((ylabel, groups))
                if missing:
                    log(f"curves_{_slug(env)}: {ylabel} not drawn for {'; '.join(missing)}: no {key} log in "
                        "these runs")
        if not panels:
            names = [f"{alg!r}" for e, alg in sorted(runs) if e == env]
            log(f"curves_{_slug(env)}: not written, no run of {', '.join(names)} logged "
                f"{' or '.join(key for key, _ in CURVE_PANELS)}")
            continue
        fig, axes = _plt().subplots(1, len(panels), figsize=(6 * len(panels), 4), squeeze=False)
        for ax, (ylabel, groups) in zip(axes[0], panels):
            for label, curves in groups:
                draw_curves(ax, label, curves)
            ax.xaxis.set_major_formatter(frames_formatter)
            ax.xaxis.set_major_locator(_plt().MaxNLocator(6))
            ax.set_xlabel("training frames")
            ax.set_ylabel(ylabel)
            ax.legend()
        fig.suptitle(f"{env}: mean across seeds, band +-1 SE")
        written += _save(fig, out, f"curves_{_slug(env)}")
    return written


def _agent_means(rows: Sequence[Mapping[str, Any]], keep) -> dict[tuple, list[float]]:
    per: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        k = keep(r)
        if k is not None:
            per[k][r["run"]].append(float(r["return"]))
    return {k: [sum(v) / len(v) for v in d.values()] for k, d in per.items()}


def _episodes(rows: Sequence[Mapping[str, Any]], keep) -> dict[tuple, list[float]]:
    """Every episode's return per key (pooled over agents)."""
    out: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        k = keep(r)
        if k is not None:
            out[k].append(float(r["return"]))
    return out


def _point(agent_means: Sequence[float], episodes: Sequence[float]) -> tuple[float, float, bool]:
    """``(mean, SE, pooled)``: the SE across agents, or over the episodes where there is one agent
    (an SE across one agent does not exist, and a bar of zero would read as certainty)."""
    if len(agent_means) > 1:
        return (*_mean_se(agent_means), False)
    return (*_mean_se(episodes), True)


def boxes_figure(rows: Sequence[Mapping[str, Any]], out: Path, weak: float, strong: float) -> list[Path]:
    """Box plots under the weak and the strong Gaussian std; where the strong std was not evaluated
    (CartPole's grid ends at 0.02), the largest evaluated std above the weak one stands in, named so."""
    written = []
    for env in sorted({r["env"] for r in rows}):
        data: dict[float, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
        for r in rows:
            if r["env"] == env and r["kind"] == "noise" and r["noise"] == "gaussian":
                data[float(r["std"])][r["algorithm"]].append(float(r["return"]))
        panels = [(weak, "weak")] if weak in data else []
        if strong in data:
            panels.append((strong, "strong"))
        elif any(s > weak for s in data):
            panels.append((max(data), "strongest evaluated"))
        if not panels:
            continue
        algs = sorted({a for std, _ in panels for a in data[std]})
        fig, axes = _plt().subplots(1, len(panels), figsize=(max(6, 1.6 * len(algs) * len(panels)), 4),
                                    sharey=True, squeeze=False)
        for ax, (std, title) in zip(axes[0], panels):
            present = [(a, data[std][a]) for a in algs if data[std].get(a)]
            ax.boxplot([v for _, v in present], tick_labels=[a for a, _ in present])
            ax.set_title(f"{title} Gaussian noise\nstd {std:g}")
            ax.set_xlabel("algorithm")
            ax.tick_params(axis="x", rotation=20)
        axes[0][0].set_ylabel("episode return")
        fig.suptitle(env)
        written += _save(fig, out, f"boxes_{_slug(env)}")
    return written


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">")


def _marker(i: int) -> dict[str, Any]:
    """A hollow marker of its own shape and size per line, so that lines on the same point all show."""
    return {"marker": _MARKERS[i % len(_MARKERS)], "markersize": max(4, 10 - 1.5 * (i % 5)), "mfc": "none"}


def noise_figure(rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    def keep(r):
        return (r["env"], r["algorithm"], r["noise"], float(r["std"])) if r["kind"] == "noise" else None

    means, episodes = _agent_means(rows, keep), _episodes(rows, keep)
    written = []
    for env in sorted({k[0] for k in means}):
        fig, ax = _plt().subplots(figsize=(6, 4))
        lines = sorted({(k[1], k[2]) for k in means if k[0] == env and k[2] != "none"})
        if not lines:
            lines = sorted({(k[1], "none") for k in means if k[0] == env})
        zero_keys = {k[1]: k for k in means if k[0] == env and k[3] == 0}
        for i, (alg, dist) in enumerate(lines):
            keys = sorted((k for k in means if k[0] == env and k[1] == alg and k[2] == dist), key=lambda k: k[3])
            if alg in zero_keys and dist != "none":
                keys = sorted([zero_keys[alg], *keys], key=lambda k: k[3])
            st = [_point(means[k], episodes[k]) for k in keys]
            pooled = " (1 agent: SE over episodes)" if any(p for _, _, p in st) else ""
            ax.errorbar([k[3] for k in keys], [s[0] for s in st], yerr=[s[1] for s in st], capsize=3,
                        **_marker(i), linestyle="-" if dist != "uniform" else "--",
                        label=f"{alg}, {dist}{pooled}")
        ax.set_xlabel("evaluation noise std")
        ax.set_ylabel("return (mean across agents +-1 SE)")
        ax.set_title(f"{env}: return vs velocity noise")
        ax.legend()
        written += _save(fig, out, f"noise_{_slug(env)}")
    return written


def attack_figure(rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    from torchrl_tg.evaluation.conditions import attacker_variant

    def keep(r):  # one line per algorithm, ball centre (the attacker's nominal std) and attacker
        if r["kind"] != "adversary":
            return None
        return (r["env"], r["algorithm"], float(r["kl_radius"]), str(r.get("std", "")),
                attacker_variant(r["condition"]))

    means, episodes = _agent_means(rows, keep), _episodes(rows, keep)
    written = []
    for env in sorted({k[0] for k in means}):
        fig, ax = _plt().subplots(figsize=(9, 4))
        lines = sorted({(k[1], k[3], k[4]) for k in means if k[0] == env})
        # the lines' points side by side around each radius (log axis), so that none hides another
        dodge = {line: 1.07 ** (i - (len(lines) - 1) / 2) for i, line in enumerate(lines)}
        several = len({c for _, c, _ in lines}) > 1
        variants = len({v for _, _, v in lines}) > 1
        for i, (alg, centre, variant) in enumerate(lines):
            keys = sorted((k for k in means if k[0] == env and (k[1], k[3], k[4]) == (alg, centre, variant)),
                          key=lambda k: k[2])
            st = [_point(means[k], episodes[k]) for k in keys]
            pooled = " (1 agent: SE over episodes)" if any(p for _, _, p in st) else ""
            label = f"{alg}, around std {centre}" if several else alg
            if variants:
                label += f", attacker {variant or 'gamma 0.99'}"
            bars = ax.errorbar([k[2] * dodge[(alg, centre, variant)] for k in keys], [s[0] for s in st], yerr=[s[1] for s in st], **_marker(i),
                               capsize=3, label=f"{label}{pooled}")
            # the reference: the same policy under the nominal noise the attacker's ball is centred on
            ref = [float(r["return"]) for r in rows if r["env"] == env and r["algorithm"] == alg
                   and r["kind"] == "noise" and r.get("noise") == "gaussian" and centre
                   and float(r["std"] or 0) == float(centre)]
            if ref and (not variants or variant == lines[-1][2]):  # one reference line per algorithm
                ax.axhline(sum(ref) / len(ref), color=bars[0].get_color(), ls="--", lw=1,
                           label=f"{alg} under Gaussian noise std {centre} (no attacker)")
        ax.set_xscale("log")
        radii = [k[2] for k in means if k[0] == env]
        ax.set_xlim(min(radii) / 2, max(radii) * 2)  # the dodge stays small next to a decade
        ax.set_xlabel("attacker KL radius (nats per step; points side by side at each radius)")
        ax.set_ylabel("return under the attacker (mean +-1 SE)")
        ax.set_title(f"{env}: return vs worst-case adversary")
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
        written += _save(fig, out, f"attack_{_slug(env)}")
    return written


def shift_figures(rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    means = _agent_means(rows, lambda r: (r["env"], r["algorithm"], float(r["mass_scale"]),
                                          float(r["friction_scale"])) if r["kind"] == "shift" else None)
    written = []
    for env, alg in sorted({(k[0], k[1]) for k in means}):
        cells = {(k[2], k[3]): sum(v) / len(v) for k, v in means.items() if k[0] == env and k[1] == alg}
        ms = sorted({m for m, _ in cells})
        fs = sorted({f for _, f in cells})
        grid = np.full((len(ms), len(fs)), np.nan)
        for (m, f), v in cells.items():
            grid[ms.index(m), fs.index(f)] = v
        fig, ax = _plt().subplots(figsize=(1.1 * len(fs) + 2.5, 0.8 * len(ms) + 2))
        im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(fs)), [f"{f:g}x" for f in fs])
        ax.set_yticks(range(len(ms)), [f"{m:g}x" for m in ms])
        ax.set_xlabel("friction scale")
        ax.set_ylabel("mass scale")
        finite = grid[np.isfinite(grid)]
        mid = (finite.min() + finite.max()) / 2 if finite.size else 0
        for i in range(len(ms)):
            for j in range(len(fs)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=8,
                            color="black" if grid[i, j] > mid else "white")
        fig.colorbar(im, ax=ax, label="mean return")
        ax.set_title(f"{env}, {alg}")
        written += _save(fig, out, f"shift_{_slug(env)}_{_slug(alg)}")
    return written


def write_figures(rows: Sequence[Mapping[str, Any]], out: str | Path, *, weak: float = 0.01,
                  strong: float = 0.1, log: Callable[[str], None] | None = None) -> list[Path]:
    """Every figure the rows have data for, into ``out`` (created); the paths written.

    ``log`` receives one line per group a figure cannot draw (default: stderr).
    """
    log = log or (lambda line: print(f"warning: {line}", file=sys.stderr, flush=True))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return (curves_figure(rows, out, log) + boxes_figure(rows, out, weak, strong) + noise_figure(rows, out)
            + attack_figure(rows, out) + shift_figures(rows, out))
