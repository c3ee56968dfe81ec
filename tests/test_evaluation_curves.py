"""The learning-curve figure never drops a group silently (issue 26, item 3).

Every group (env, ``algorithm``) is drawn, also one whose runs share no frames (each run then on its
own); no legend entry is left with nothing drawn; a group no run of which logged the panel's metric
is named in a warning. The runs are folders holding only a CSV log.
"""

from __future__ import annotations

import numpy as np

from torchrl_tg.evaluation.figures import write_figures


def _logged_run(folder, curve):
    scalars = folder / "logs" / folder.name / "scalars" / "eval"
    scalars.mkdir(parents=True)
    (scalars / "return_mean.csv").write_text("".join(f"{f},{v}\n" for f, v in curve))
    return str(folder)


def _rows(groups):
    return [{"env": "E", "algorithm": alg, "run": run, "selection": "final", "kind": "noise", "noise": "gaussian",
             "std": "0.01", "condition": "gaussian_std0.01", "return": "1.0"}
            for alg, runs in groups.items() for run in runs]


def _drawn_legends(monkeypatch):
    """Captures, per saved figure, every legend entry and whether its artist shows anything."""
    from torchrl_tg.evaluation import figures

    seen = {}
    real = figures._save

    def save(fig, out, stem):
        if not stem.startswith("curves_"):
            return real(fig, out, stem)
        entries = []
        for ax in fig.axes:
            handles, labels = ax.get_legend_handles_labels()
            for h, lab in zip(handles, labels):
                x, y = (np.asarray(v, dtype=float) for v in h.get_data())
                finite = np.isfinite(x) & np.isfinite(y)
                visible = len(set(x[finite])) > 1 or (finite.any() and h.get_marker() not in (None, "None", "", " "))
                entries.append((lab, visible))
        seen[stem] = entries
        return real(fig, out, stem)

    monkeypatch.setattr(figures, "_save", save)
    return seen


def test_the_curve_figure_draws_every_group_whose_runs_share_no_frames(tmp_path, monkeypatch):
    seen = _drawn_legends(monkeypatch)
    groups = {
        "apart": [_logged_run(tmp_path / "a0", [(2048, 10.0)]), _logged_run(tmp_path / "a1", [(6144, 20.0)])],
        "touching": [_logged_run(tmp_path / "t0", [(0, 1.0), (2048, 10.0)]),
                     _logged_run(tmp_path / "t1", [(2048, 20.0), (6144, 30.0)])],
        "together": [_logged_run(tmp_path / "g0", [(0, 1.0), (2048, 2.0)]),
                     _logged_run(tmp_path / "g1", [(0, 3.0), (2048, 4.0)])],
    }
    write_figures(_rows(groups), tmp_path / "figures")
    entries = seen["curves_E"]
    assert all(visible for _, visible in entries), entries  # no legend entry without a line or marker
    assert sorted(lab.split(" (")[0] for lab, _ in entries) == ["apart", "together", "touching"]


def test_a_group_the_curve_figure_cannot_draw_is_named(tmp_path, monkeypatch):
    seen = _drawn_legends(monkeypatch)
    (tmp_path / "n0").mkdir()
    groups = {"logged": [_logged_run(tmp_path / "l0", [(0, 1.0), (2048, 2.0)])], "silent": [str(tmp_path / "n0")]}
    lines = []
    write_figures(_rows(groups), tmp_path / "figures", log=lines.append)
    assert [lab.split(" (")[0] for lab, _ in seen["curves_E"]] == ["logged"]
    eval_line = [line for line in lines if "evaluation return" in line]
    assert len(eval_line) == 1 and "'silent'" in eval_line[0] and str(tmp_path / "n0") in eval_line[0]
    assert "'logged'" not in eval_line[0]


def test_an_env_with_no_curve_at_all_is_named(tmp_path):
    (tmp_path / "n0").mkdir()
    lines = []
    written = write_figures(_rows({"silent": [str(tmp_path / "n0")]}), tmp_path / "figures", log=lines.append)
    assert not any(p.name.startswith("curves_") for p in written)
    assert lines == ["curves_E: not written, no run of 'silent' logged eval/return_mean or train/episode_return"]
