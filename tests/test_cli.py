"""The command-line programs are thin wrappers: each parses, calls a library function, writes.

- ``torchrl_tg.tabular.experiments`` (``torchrl-tg-tabular``) over ``run_experiment``;
- ``torchrl_tg.evaluation.summarize`` (``torchrl-tg-summarize``) over ``summarize_runs``;
- ``torchrl_tg.evaluation.cli`` (``torchrl-tg-evaluate``), tested in ``tests/test_evaluation.py``.

Each library function returns what its program writes; the programs run as ``python -m`` and
are registered as console scripts; bad input ends with one line naming the problem.
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

from torchrl_tg.evaluation.runs import run_label
from torchrl_tg.evaluation.summarize import summarize_runs
from torchrl_tg.stats import sample_stats
from torchrl_tg.tabular.experiments import run_experiment
from torchrl_tg.training.config import compose_config

ROOT = Path(__file__).resolve().parents[1]
PROGRAMS = {
    "torchrl-tg-evaluate": "torchrl_tg.evaluation.cli",
    "torchrl-tg-summarize": "torchrl_tg.evaluation.summarize",
    "torchrl-tg-tabular": "torchrl_tg.tabular.experiments",
}


def _python_m(module: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, env=env, timeout=300)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _same_rows(read: list[dict[str, str]], rows: list[dict]) -> None:
    assert len(read) == len(rows)
    for got, want in zip(read, rows, strict=True):
        assert list(got) == list(want)
        for key, value in want.items():
            if isinstance(value, str):
                assert got[key] == value, key
            else:
                assert float(got[key]) == pytest.approx(float(value), rel=1e-12, abs=0), key


def _json(obj):
    return json.loads(json.dumps(obj))  # what json.dump writes (tuples become lists, NaN stays)


def _untimed(obj):
    """``obj`` without its wall-clock ``seconds`` entries (the only field that is not seeded)."""
    if isinstance(obj, dict):
        return {k: _untimed(v) for k, v in obj.items() if k != "seconds"}
    return obj


def _nan_equal(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_nan_equal(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_nan_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


# ----------------------------------------------------------------------------- registration
@pytest.mark.parametrize("script,module", sorted(PROGRAMS.items()))
def test_console_scripts_point_at_the_mains(script, module):
    try:
        eps = importlib.metadata.entry_points(group="console_scripts")
    except Exception:  # noqa: BLE001
        pytest.skip("package metadata unavailable")
    found = {ep.name: ep.value for ep in eps if ep.name.startswith("torchrl-tg-")}
    if not found:
        pytest.skip("torchrl_tg installed without its scripts (re-run pip install -e .)")
    assert found[script] == f"{module}:main"


# ----------------------------------------------------------------------------- tabular
def test_tabular_cli_writes_what_the_library_returns(tmp_path):
    res = _python_m("torchrl_tg.tabular.experiments", "larger-maps", "--quick", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    lib = run_experiment("larger-maps", quick=True)  # seeded: the same numbers, no files
    want = _untimed(_json(lib["summary"]))
    assert _untimed(json.loads((tmp_path / "larger_maps.json").read_text())) == want
    assert _untimed(json.loads(res.stdout)) == want
    _same_rows(_read_csv(tmp_path / "larger_maps.csv"), lib["tables"]["larger_maps"])
    assert (tmp_path / "larger_maps.png").stat().st_size > 0


def _main_error(main, argv, capsys) -> str:
    """Runs a program's ``main`` in-process and returns its error line (exit status 2)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_tabular_cli_refuses_unknown_experiment(tmp_path, capsys):
    from torchrl_tg.tabular.experiments import main

    err = _main_error(main, ["nope", "--out", str(tmp_path)], capsys)
    assert err.startswith("usage: torchrl-tg-tabular") and "invalid choice: 'nope'" in err


# ----------------------------------------------------------------------------- labels
@pytest.mark.parametrize(
    "cfg,label",
    [
        # algorithm and adversary are separate choices (the only layout since upgrade_config went)
        ({"algo": {"name": "ppo"}, "adversary": {"name": "tg"}, "env": {"noise": {"distribution": "gaussian"}}}, "tg_ppo"),
        ({"algo": {"name": "ppo"}, "adversary": {"name": "none"}, "env": {"noise": {"distribution": "none"}}}, "ppo"),
        ({"algo": {"name": "ppo"}, "adversary": {"name": "none"}, "env": {"noise": {"distribution": "gaussian"}}}, "ppo-G"),
        ({"algo": {"name": "ppo"}, "adversary": {"name": "none"}, "env": {"noise": {"distribution": "uniform"}}}, "ppo-U"),
        ({"algo": {"name": "ac"}, "adversary": {"name": "tg"}, "env": {"noise": {"distribution": "gaussian"}}}, "tg_ac"),
        ({"algo": {"name": "pg"}, "adversary": {"name": "none"}, "env": {"noise": {"distribution": "none"}}}, "pg"),
    ],
)
def test_run_label_from_the_config(cfg, label):
    before = json.dumps(cfg)
    assert run_label(cfg) == label
    assert json.dumps(cfg) == before  # the caller's config is not modified


@pytest.mark.parametrize(
    "overrides,label",
    [(["algo=tg_ppo"], "tg_ppo"), (["algo=ppo"], "ppo-G"), (["algo=ppo", "env.noise.distribution=none"], "ppo"),
     (["algo=ppo", "adversary=tg"], "tg_ppo"), (["algo=ac", "env.noise.distribution=uniform"], "ac-U")],
)
def test_run_label_of_composed_configs(overrides, label):
    assert run_label(compose_config(["env=cartpole", *overrides])) == label


def test_run_label_names_a_bad_noise_distribution():
    cfg = {"algo": {"name": "ppo"}, "adversary": {"name": "none"}, "env": {"noise": {"distribution": "laplace"}}}
    with pytest.raises(ValueError, match="env.noise.distribution"):
        run_label(cfg)


# ----------------------------------------------------------------------------- summarize
def _fake_run(root: Path, name: str, *, cfg: dict, final: float, curve: list[tuple[int, float]]) -> Path:
    run = root / name
    (run / "logs" / name / "scalars" / "eval").mkdir(parents=True)
    (run / "logs" / name / "scalars" / "eval" / "return_mean.csv").write_text(
        "".join(f"{f},{v}\n" for f, v in curve))
    summary = {"config": cfg, "frames": curve[-1][0], "train_return_last100": final - 1.0,
               "final_eval": {"return_mean": final, "return_sem": 0.5, "episodes": 10}}
    (run / "summary.json").write_text(json.dumps(summary))
    return run


def _cfg(algo: str, adversary: str | None, dist: str, seed: int) -> dict:
    cfg = {"algo": {"name": algo}, "adversary": {}, "env": {"id": "Hopper-v5", "noise": {"distribution": dist}},
           "seed": seed}
    if adversary is not None:
        cfg["adversary"]["name"] = adversary
    return cfg


@pytest.fixture
def fake_runs(tmp_path):
    runs = [
        _fake_run(tmp_path, "tg0", cfg=_cfg("ppo", "tg", "gaussian", 0), final=2.0, curve=[(0, 1.0), (100, 2.0)]),
        _fake_run(tmp_path, "tg1", cfg=_cfg("ppo", "tg", "gaussian", 1), final=4.0, curve=[(0, 1.5), (100, 4.0)]),
        _fake_run(tmp_path, "dr0", cfg=_cfg("ppo", "none", "gaussian", 0), final=10.0, curve=[(0, 3.0), (100, 10.0)]),
    ]
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    return [*runs, unfinished]


def test_summarize_runs_hand_computed(fake_runs):
    report = summarize_runs(fake_runs)
    assert [r["label"] for r in report["rows"]] == ["tg_ppo", "tg_ppo", "ppo-G"]  # unfinished skipped
    hop = report["summary"]["Hopper-v5"]
    # tg_ppo: returns 2 and 4: mean 3, sem sqrt(2)/sqrt(2) = 1
    assert hop["tg_ppo"] == {"final_return_mean": 3.0, "sem_over_seeds": 1.0, "seeds": 2, "per_seed": [2.0, 4.0]}
    assert hop["ppo-G"]["final_return_mean"] == 10.0 and math.isnan(hop["ppo-G"]["sem_over_seeds"])
    assert hop["ppo-G"]["seeds"] == 1


def test_summarize_writes_what_it_returns(fake_runs, tmp_path):
    out = tmp_path / "sum"
    report = summarize_runs(fake_runs, out=out)
    assert _nan_equal(json.loads((out / "summary.json").read_text()), _json(report["summary"]))
    _same_rows(_read_csv(out / "runs.csv"), report["rows"])
    assert (out / "curves.png").stat().st_size > 0


def test_summarize_python_m(fake_runs, tmp_path):
    out = tmp_path / "cli"
    res = _python_m("torchrl_tg.evaluation.summarize", *map(str, fake_runs), "--out", str(out))
    assert res.returncode == 0, res.stderr
    lib = summarize_runs(fake_runs)
    assert _nan_equal(json.loads((out / "summary.json").read_text()), _json(lib["summary"]))
    assert _nan_equal(json.loads(res.stdout), _json(lib["summary"]))
    _same_rows(_read_csv(out / "runs.csv"), lib["rows"])


def test_summarize_refuses_clearly(tmp_path, capsys):
    from torchrl_tg.evaluation.summarize import main

    (tmp_path / "empty").mkdir()
    err = _main_error(main, [str(tmp_path / "empty"), "--out", str(tmp_path / "o")], capsys)
    assert err == "torchrl-tg-summarize: error: no finished run (summary.json) among the given directories\n"
    assert not (tmp_path / "o").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "summary.json").write_text('{"frames": 3}')
    with pytest.raises(ValueError, match="is not a training summary"):
        summarize_runs([bad])


def test_committed_results_regroup_exactly():
    """The grouping code reproduces the committed summaries from their own per-run tables.

    The ``robustness.json`` files were written by the retired ``torchrl-tg-robustness``: per env,
    label and evaluation std, the mean over seeds of each run's mean return and its standard error.
    """
    from torchrl_tg.evaluation.summarize import group_final_returns

    res = ROOT / "docs" / "results"
    for folder in ("parity", "learning_check/training"):
        rows = [{**r, "final_return_mean": float(r["final_return_mean"])} for r in _read_csv(res / folder / "runs.csv")]
        committed = json.loads((res / folder / "summary.json").read_text())
        regrouped = group_final_returns(rows)
        assert regrouped.keys() == committed.keys()
        for env in committed:
            for label, want in committed[env].items():
                got = regrouped[env][label]
                assert got["seeds"] == want["seeds"] and got["per_seed"] == want["per_seed"]
                assert got["final_return_mean"] == pytest.approx(want["final_return_mean"], rel=1e-12)
                assert got["sem_over_seeds"] == pytest.approx(want["sem_over_seeds"], rel=1e-12)
    for env in ("hopper", "inverted_pendulum"):
        rows = [{**r, "eval_std": float(r["eval_std"]), "return_mean": float(r["return_mean"])}
                for r in _read_csv(res / "learning_check" / env / "robustness.csv")]
        committed = json.loads((res / "learning_check" / env / "robustness.json").read_text())
        groups = defaultdict(list)
        for r in rows:
            groups[(r["env"], r["label"], str(r["eval_std"]))].append(r["return_mean"])
        for e in committed:
            for label in committed[e]:
                for std, want in committed[e][label].items():
                    got = sample_stats(groups[(e, label, std)])
                    assert got.n == want["seeds"]
                    assert got.mean == pytest.approx(want["mean"], rel=1e-12)
                    assert got.sem == pytest.approx(want["sem"], rel=1e-12, abs=1e-9)
