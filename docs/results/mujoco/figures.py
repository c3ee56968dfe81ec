"""The MuJoCo experiment's figures, in the thesis's form, from the committed CSVs.

    python docs/results/mujoco/figures.py            # reads curves.csv, episodes.csv here

- ``curves_<env>.png``: training curves (thesis Figures 5.6-5.7): the mean training-episode return
  across the 15 agents of each method over frames, with a +-1 SE band (``curves.csv``, written by
  ``campaign.py collect``).
- ``boxes_<env>.png``: one panel per evaluation condition (weak, strong and, once attacked, the
  strongest of attacks): a box per method of its agents' mean returns, every agent drawn as a
  point (thesis Figure 5.9 boxes episodes; here the unit is the agent, as in the statistics).
- ``grid_<env>.png``: the mass x friction phase (``grid_agents.csv``), one panel per method: the
  mean across agents at each grid point as a colour (one scale for every panel of an env) and as
  text with its SE across agents.
- ``sweep_<env>.png``: the exploratory noise-level sweep (``sweep.csv``, written by ``analyze.py
  --sweep``): per method the mean across agents +- SE against the Gaussian std, and the mean as a
  fraction of the method's weak-noise mean with its 95% interval; a grey band marks what the
  thesis's own tables lose from its weak to its strong condition (the range over its three methods).
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
#: methods in the order of PLAN.md, with the labels the figures show
METHODS = {"ppo": "PPO", "ppo-G": "DR-G PPO", "ppo-U": "DR-U PPO", "tg_thesis": "TG-PPO (thesis)",
           "tg_default": "TG-PPO (default)", "kl_ball": "DR over TG's KL ball",
           "ppo-G_3M": "DR-G PPO, 3M", "tg_thesis_3M": "TG-PPO (thesis), 3M", "tg_default_3M": "TG-PPO (default), 3M"}
#: one colour per method in every figure (the thesis's: DR-G blue, DR-U red, TG-PPO green)
COLORS = {"ppo": "tab:gray", "ppo-G": "tab:blue", "ppo-U": "tab:red", "tg_thesis": "tab:green",
          "tg_default": "tab:olive", "kl_ball": "tab:purple",
          # the 3M-frame extension (PLAN.md change log 2026-12-21 06:00): darker shades of its 1M methods'
          "ppo-G_3M": "navy", "tg_thesis_3M": "darkgreen", "tg_default_3M": "darkolivegreen"}
#: the campaign's env names (curves.csv) -> the env ids (episodes.csv), which name the figures
ENV_IDS = {"hopper_v4": "Hopper-v4", "walker2d_v4": "Walker2d-v4", "halfcheetah_v4": "HalfCheetah-v4"}
CONDITIONS = {"gaussian_std0.01": "weak (std 0.01)", "gaussian_std0.1": "strong (std 0.1)",
              "strongest_kl0.1_std0.01": "strongest of 4 attacks\n(KL 0.1 around std 0.01)",
              "strongest_kl0.1_std0.1": "strongest of 4 attacks\n(KL 0.1 around std 0.1)"}


def curves_figures(path: Path, out: Path) -> list[Path]:
    from torchrl_tg.evaluation.figures import frames_formatter, pyplot, save_figure

    plt = pyplot({"font.size": 10, "legend.fontsize": 8})
    by_env: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    with path.open() as f:
        for r in csv.DictReader(f):
            by_env[ENV_IDS.get(r["env"], r["env"])][r["method"]].append(r)
    written = []
    for env, methods in by_env.items():
        # up to six methods the legend fits in the empty upper left; Hopper's nine (the 3M
        # extension) go in two columns under the axes, where they cover no curve
        below = len(methods) > 6
        fig, ax = plt.subplots(figsize=(6, 5.6) if below else (6, 4))
        for method in [m for m in METHODS if m in methods]:
            rows = methods[method]
            x = [int(r["frames"]) for r in rows]
            m = [float(r["return_mean"]) for r in rows]
            se = [float(r["return_se"]) for r in rows]
            (line,) = ax.plot(x, m, label=f"{METHODS[method]} ({rows[0]['seeds']} agents)", color=COLORS[method])
            ax.fill_between(x, [a - b for a, b in zip(m, se)], [a + b for a, b in zip(m, se)],
                            color=line.get_color(), alpha=0.25, linewidth=0)
        ax.xaxis.set_major_formatter(frames_formatter)
        ax.set_xlabel("training frames per agent")
        ax.set_ylabel("training episode return (mean +- SE)")
        ax.set_title(env)
        if below:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncols=2, frameon=False)
        else:
            ax.legend(loc="upper left")
        written += save_figure(fig, out / f"curves_{env}.png")
    return written


def boxes_figures(path: Path, out: Path) -> list[Path]:
    from torchrl_tg.evaluation.figures import pyplot, save_figure

    plt = pyplot({"font.size": 10})
    episodes: dict[tuple[str, str, str, str], list[float]] = defaultdict(list)
    with path.open() as f:
        for r in csv.DictReader(f):
            episodes[(r["env"], r["condition"], r["method"], r["seed"])].append(float(r["return"]))
    agent_means: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for (env, cond, method, _seed), returns in sorted(episodes.items()):
        agent_means[env][cond][method].append(sum(returns) / len(returns))
    written = []
    for env, conds in agent_means.items():
        panels = [c for c in CONDITIONS if c in conds]
        fig, axes = plt.subplots(1, len(panels), figsize=(3.8 * len(panels) + 1, 4.4), squeeze=False)
        for ax, cond in zip(axes[0], panels):
            methods = [m for m in METHODS if m in conds[cond]]
            data = [conds[cond][m] for m in methods]
            ax.boxplot(data, showfliers=False)
            for i, (method, values) in enumerate(zip(methods, data), start=1):
                ax.scatter([i + 0.12 * ((k % 5) - 2) / 2 for k in range(len(values))], values, s=8, alpha=0.7,
                           color=COLORS[method])
            ax.set_xticks(range(1, len(methods) + 1),
                          [f"{METHODS[m]} ({len(conds[cond][m])})" for m in methods], rotation=35, ha="right",
                          rotation_mode="anchor")
            ax.set_title(CONDITIONS[cond])
            ax.set_ylabel("agent's mean return over 50 episodes")
        fig.suptitle(f"{env}: one point per agent")
        written += save_figure(fig, out / f"boxes_{env}.png")
    return written


def grid_figures(path: Path, out: Path) -> list[Path]:
    from torchrl_tg.evaluation.figures import pyplot, save_figure
    from torchrl_tg.stats import sample_stats

    plt = pyplot({"font.size": 9})
    per: dict[str, dict[str, dict[tuple[float, float], list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list)))
    with path.open() as f:
        for r in csv.DictReader(f):
            per[r["env"]][r["method"]][(float(r["mass_scale"]), float(r["friction_scale"]))].append(
                float(r["return_mean"]))
    written = []
    for env, methods in per.items():
        names = [m for m in METHODS if m in methods]
        stats = {m: {k: sample_stats(v) for k, v in methods[m].items()} for m in names}
        masses = sorted({k[0] for m in names for k in stats[m]})
        frictions = sorted({k[1] for m in names for k in stats[m]})
        lo = min(s.mean for m in names for s in stats[m].values())
        hi = max(s.mean for m in names for s in stats[m].values())
        # the last, narrow column holds the colour bar (a bar stolen from the panels overlaps them)
        fig, axes = plt.subplots(1, len(names) + 1, figsize=(2.6 * len(names) + 1.2, 3.2), squeeze=False,
                                 gridspec_kw={"width_ratios": [1] * len(names) + [0.07]})
        for ax, method in zip(axes[0], names):
            grid = [[stats[method][(m, fr)].mean if (m, fr) in stats[method] else float("nan") for fr in frictions]
                    for m in masses]
            image = ax.imshow(grid, origin="lower", cmap="viridis", vmin=lo, vmax=hi)
            for i, m in enumerate(masses):
                for j, fr in enumerate(frictions):
                    if (m, fr) in stats[method]:
                        st = stats[method][(m, fr)]
                        ax.text(j, i, f"{st.mean:.0f}\n+-{st.sem:.0f}", ha="center", va="center", fontsize=7,
                                color="white" if st.mean < (lo + hi) / 2 else "black")
            ax.set_xticks(range(len(frictions)), [f"{x:g}" for x in frictions])
            ax.set_yticks(range(len(masses)), [f"{x:g}" for x in masses])
            ax.set_xlabel("friction scale")
            ax.set_ylabel("mass scale")
            agents = max(s.n for s in stats[method].values())
            ax.set_title(f"{METHODS[method]} ({agents})")
        fig.colorbar(image, cax=axes[0][-1], label="mean return across agents")
        fig.suptitle(f"{env}: mass x friction shifts under Gaussian std 0.01 (mean +- SE across agents)")
        written += save_figure(fig, out / f"grid_{env}.png")
    return written


def sweep_figures(path: Path, out: Path) -> list[Path]:
    sys.path.insert(0, str(HERE))  # analyze.py's THESIS table, beside this file
    from analyze import THESIS

    from torchrl_tg.evaluation.figures import pyplot, save_figure

    plt = pyplot({"font.size": 9, "legend.fontsize": 7})
    per: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    with path.open() as f:
        for r in csv.DictReader(f):
            per[r["env"]][r["method"]].append(r)
    written = []
    for env, methods in per.items():
        fig, (ax, rel) = plt.subplots(1, 2, figsize=(10, 4.2))
        for method in [m for m in METHODS if m in methods]:
            rows = sorted(methods[method], key=lambda r: float(r["std"]))
            x = [float(r["std"]) for r in rows]
            m, se = [float(r["mean"]) for r in rows], [float(r["se_agents"]) for r in rows]
            style = {"color": COLORS[method], "marker": "o", "markersize": 3,
                     "linestyle": "--" if method.endswith("_3M") else "-"}
            ax.errorbar(x, m, yerr=se, capsize=2, label=METHODS[method], **style)
            kept = [r for r in rows if r.get("of_weak")]
            rel.plot([float(r["std"]) for r in kept], [float(r["of_weak"]) for r in kept], **style)
            rel.fill_between([float(r["std"]) for r in kept], [float(r["of_weak_low"]) for r in kept],
                             [float(r["of_weak_high"]) for r in kept], color=COLORS[method], alpha=0.12, linewidth=0)
        name = env.split("-")[0]
        kept_thesis = [THESIS["strong"][m][name][0] / THESIS["weak"][m][name][0] for m in THESIS["strong"]
                       if name in THESIS["strong"][m]]
        if kept_thesis:
            rel.axhspan(min(kept_thesis), max(kept_thesis), color="0.6", alpha=0.35, linewidth=0,
                        label="thesis: its strong / its weak")
            rel.legend(loc="lower left")
        stds = sorted({float(r["std"]) for rows in methods.values() for r in rows})
        for a in (ax, rel):
            a.set_xscale("log")
            a.set_xticks(stds, [f"{x:g}" for x in stds])
            a.minorticks_off()
            a.set_xlabel("Gaussian velocity noise std (log scale)")
        ax.set_ylabel("mean return across agents (+- SE)")
        rel.set_ylabel("fraction of the method's std-0.01 mean (95% CI)")
        ax.legend(loc="lower left")
        fig.suptitle(f"{env}: evaluation under velocity noise of growing std (exploratory)")
        written += save_figure(fig, out / f"sweep_{env}.png")
    return written


def main(argv: list[str] | None = None) -> int:
    import argparse

    sys.path.insert(0, str(ROOT))
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--curves", type=Path, default=HERE / "curves.csv")
    p.add_argument("--episodes", type=Path, default=HERE / "episodes.csv")
    p.add_argument("--grid", type=Path, default=HERE / "grid_agents.csv")
    p.add_argument("--sweep", type=Path, default=HERE / "sweep.csv")
    p.add_argument("--out", type=Path, default=HERE / "figures")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    written = []
    if a.curves.is_file():
        written += curves_figures(a.curves, a.out)
    if a.episodes.is_file():
        written += boxes_figures(a.episodes, a.out)
    if a.grid.is_file():
        written += grid_figures(a.grid, a.out)
    if a.sweep.is_file():
        written += sweep_figures(a.sweep, a.out)
    print("\n".join(map(str, written)) or "no data yet")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
