"""Golden numbers: what two tiny batches of training produce, pinned so that a change to the maths fails.

Two kinds of golden, both from the training entry point (``compose_config`` + ``run``):

- **Parameter checksums** (``tests/data/golden_checksums.json``): written by the pre-redesign
  ``train.run`` (commit cc8a18b) for PPO and TG-PPO on CartPole and Hopper with both collectors.
  Bitwise on a machine type with a recording, so a refactor that changes any number a seed produces
  fails there. Across machine types they are nearly blind: Adam's first steps are ``lr * g / |g|``,
  so a 1e-3 change to a coefficient moves a parameter sum by ~3e-8 relative, the size of the
  measured cross-machine rounding (1e-8..7e-8). Defaults changed on purpose since cc8a18b are pinned
  back to the values the checksums were recorded with (``RECORDED_WITH``).
- **Logged metrics** (``tests/data/golden_metrics.json``): every scalar the run logs for each of its
  two batches (``train/`` and ``adversary/`` losses, clip fraction, approximate KLs, gradient norm,
  the adversary's KL, ``beta``, ratio and ESS statistics, returns, evaluation). These are sums and
  means over the batch, first order in every coefficient of either player's objective and only as
  noisy as float32 rounding, so they see small changes on every machine type. Each value carries its
  own tolerance, fixed when it was recorded (``python -m tests.record_goldens``)::

      tol = max(METRIC_RTOL * |value|, SPREAD_FACTOR * spread)

  where ``spread`` is the largest difference measured between the recording and the same run with
  torch's CPU kernels dispatched for AVX2 and for no vector extension (``ATEN_CPU_CAPABILITY``, with
  ``MKL_ENABLE_INSTRUCTIONS`` to match) and with ``torch_threads=2``. That emulation is
  representative: it moves the parameter checksums by 5e-8..7e-8 relative, as much as the two real
  machine types recorded in ``golden_checksums.json`` differ (7.4e-8). ``spread`` covers the metrics
  whose rounding is larger than their value suggests (a KL near 0 in float32, a difference of two
  returns); ``METRIC_RTOL`` the well-conditioned ones, whose measured spread is ~1e-7 relative.

The cases: the checksum cases (the thesis-like settings: fixed beta, nominal collection, no
adversary clip); the defaults of ``algo=tg_ppo`` (a KL budget, adversarial collection, a clipped
adversary surrogate); ``ACTIVE`` cases in which every term of both objectives is active within two
batches (raised learning rates, nominal collection with state correction, an entropy bonus), so
that a 1e-3 relative change to any coefficient moves some metric by several tolerances
(:func:`test_a_small_change_to_a_coefficient_fails`, slow); a seed group (``num_seeds=2``) whose
every seed must match its own single run's golden; and each ``conf/experiment/thesis_*`` preset
(with its TG variant where the sweep has one, and DR-U for ``thesis_mujoco_dr``).
"""

from __future__ import annotations

import csv
import importlib
import json
import math
from pathlib import Path
from typing import Any

import pytest
import torch

from torchrl_tg.training.config import compose_config, has_adversary

DATA = Path(__file__).parent / "data"

#: machine type -> case -> group -> [sum, sum of |.|]; the same code rounds differently on another
#: CPU vendor or instruction set (MKL's kernel dispatch, MuJoCo): measured 1e-8..7e-8 relative
#: between the two recorded machine types (both recorded with cc8a18b's code)
RECORDINGS = {k: v for k, v in json.loads((DATA / "golden_checksums.json").read_text()).items()
              if not k.startswith("_")}
CASES = sorted({case for recording in RECORDINGS.values() for case in recording})
#: across machine types: 14x the largest measured difference between two machine types (7.4e-8).
#: Not a test of the maths: a 1e-3 change to the adversary's KL weight moves the checksums by only
#: 2.5e-8..5e-8 relative; the logged-metric goldens below are what catches such changes.
CROSS_MACHINE_RTOL = 1e-6

#: the golden metrics, their tolerances and how they were recorded (``tests/record_goldens.py``)
METRICS_PATH = DATA / "golden_metrics.json"
#: floor of a metric's tolerance, relative to its value: ~100x the float32 rounding of a
#: well-conditioned mean (measured ~1e-7), ~100x below a 1e-3 change to a term carrying 10% of it
METRIC_RTOL = 1e-5
#: a metric's tolerance is at least this many times its measured rounding spread (see above)
SPREAD_FACTOR = 10.0


def numerics_signature() -> str:
    """``"<cpu vendor> <torch cpu capability>"``, e.g. ``"AuthenticAMD AVX2"`` (the recordings' key)."""
    vendor = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("vendor_id"):
                vendor = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{vendor} {torch.backends.cpu.get_cpu_capability()}"


TINY = ["collector.frames_per_batch=128", "collector.total_frames=256", "algo.num_epochs=2",
        "algo.num_minibatches=4", "eval.episodes=1", "eval.max_steps=30", "eval.interval=128",
        "logger=csv", "logger.progress_bar=false"]

#: the adversary's settings at cc8a18b: a fixed beta of 1 (``adversary.kl_target`` did not exist),
#: nominal collection, the unclipped transition-gradient surrogate
RECORDED_WITH = {"kl_target": None, "beta": 1.0, "collection": "nominal", "clip_epsilon": None}

#: every term of both players' objectives active within two tiny batches: the agent's ratio clip
#: (lr 3e-3), its entropy bonus, gradient-norm clipping, the adversary far enough from nominal
#: (lr 3e-2) that its KL term and its clip matter, a KL budget whose dual step moves beta by ~1/2
#: (kl_lr 0.1), and nominal collection
#: with state correction, so the transition ratios and state weights vary in the second batch
ACTIVE = ["algo=tg_ppo", "optim.lr=0.003", "adversary.lr=0.03", "adversary.kl_lr=0.1",
          "adversary.collection=nominal", "adversary.state_correction=true", "algo.entropy_coeff=0.01"]

#: case -> overrides (before ``TINY``) of the metric goldens that are not checksum cases
METRIC_CASES: dict[str, list[str]] = {
    "default-tg_ppo-hopper": ["env=hopper", "algo=tg_ppo"],
    "default-tg_ppo-cartpole": ["env=cartpole", "algo=tg_ppo"],
    "active-hopper": ["env=hopper", *ACTIVE],
    "active-cartpole": ["env=cartpole", *ACTIVE],
    "active-hopper-seed1": ["env=hopper", *ACTIVE, "seed=1"],  # checked through the seed group
    "thesis_cartpole_ac": ["+experiment=thesis_cartpole_ac"],
    "thesis_cartpole_ac-tg_ac": ["+experiment=thesis_cartpole_ac", "algo=tg_ac"],
    "thesis_cartpole_pg": ["+experiment=thesis_cartpole_pg"],
    "thesis_cartpole_pg-tg_pg": ["+experiment=thesis_cartpole_pg", "algo=tg_pg"],
    "thesis_mujoco_dr": ["+experiment=thesis_mujoco_dr"],
    "thesis_mujoco_dr-uniform": ["+experiment=thesis_mujoco_dr", "env.noise.distribution=uniform"],
    "thesis_mujoco_tg": ["+experiment=thesis_mujoco_tg"],
}
#: the seed group: ``num_seeds=2`` of a case; seed s is checked against ``SEED_GROUP_CASES[s]``
SEED_GROUP = ("active-hopper", 2)
SEED_GROUP_CASES = ("active-hopper", "active-hopper-seed1")


# ---------------------------------------------------------------------------------- the runs
def train(cfg: Any, out_dir: Path) -> dict[str, Any]:
    """Trains ``cfg`` into ``out_dir`` through the package's training entry point; its summary.

    The one place these tests reach the training package: the entry point is looked up where it
    lives (``torchrl_tg.training.job.run``, formerly ``trainer.run`` / ``seeds.run_seeds``).
    """
    try:
        run = importlib.import_module("torchrl_tg.training.job").run
    except (ImportError, AttributeError):
        if int(cfg.get("num_seeds", 1)) > 1:
            run = importlib.import_module("torchrl_tg.training.seeds").run_seeds
        else:
            run = importlib.import_module("torchrl_tg.training.trainer").run
    return run(cfg, out_dir)


def logged_metrics(run_dir: Path) -> dict[str, list[float]]:
    """``name -> [value per logged batch]`` from the CSV logs under ``run_dir`` (``time/`` left out:
    wall-clock times are not goldens)."""
    out: dict[str, list[float]] = {}
    for path in sorted(Path(run_dir).rglob("*.csv")):
        parts = path.relative_to(run_dir).with_suffix("").parts
        if "scalars" not in parts:
            continue
        name = "/".join(parts[parts.index("scalars") + 1:])
        if name.startswith("time/"):
            continue
        with path.open() as f:
            out[name] = [float(row[1]) for row in csv.reader(f) if row]
    return out


def case_config(case: str, extra: tuple[str, ...] = ()) -> Any:
    """The config of a golden case (checksum cases with ``RECORDED_WITH`` pinned)."""
    if case in METRIC_CASES:
        return compose_config([*METRIC_CASES[case], *TINY, *extra])
    env, algo, collector = case.split("-")
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector={collector}", *TINY, *extra])
    if has_adversary(cfg):
        for field, value in RECORDED_WITH.items():
            cfg.adversary[field] = value
    return cfg


def load_metric_goldens() -> dict[str, dict[str, list[list[float]]]]:
    """``case -> metric -> [[value, tolerance, spread] per batch]`` (empty before the first recording)."""
    if not METRICS_PATH.is_file():
        return {}
    return json.loads(METRICS_PATH.read_text())["cases"]


def metric_mismatches(got: dict[str, list[float]], golden: dict[str, list[list[float]]]) -> list[str]:
    """The golden metrics ``got`` misses or is outside the tolerance of (new metrics are allowed)."""
    bad = []
    for name, batches in sorted(golden.items()):
        values = got.get(name)
        if values is None or len(values) != len(batches):
            bad.append(f"{name}: logged {values}, golden {[b[0] for b in batches]}")
            continue
        for i, (value, (gold, tol, *_)) in enumerate(zip(values, batches)):
            if not (math.isfinite(value) and abs(value - gold) <= tol):
                bad.append(f"{name}[batch {i}]: {value!r} vs golden {gold!r} (|diff| {abs(value - gold):.3g} "
                           f"> tol {tol:.3g}, {abs(value - gold) / max(tol, 1e-300):.1f} tolerances)")
    return bad


def _assert_metrics(case: str, got: dict[str, list[float]]) -> None:
    goldens = load_metric_goldens()
    assert case in goldens, f"no metric golden for {case}: record it with `python -m tests.record_goldens`"
    bad = metric_mismatches(got, goldens[case])
    assert not bad, f"{case}: {len(bad)} logged metrics off their goldens:\n  " + "\n  ".join(bad)


def _checksum(models: dict) -> dict[str, list[float]]:
    out = {}
    for group, state in models.items():
        total = absolute = 0.0
        for key in sorted(state):
            v = state[key]
            if torch.is_tensor(v) and v.is_floating_point():
                total += float(v.double().sum())
                absolute += float(v.double().abs().sum())
        out[group] = [total, absolute]
    return out


# --------------------------------------------------------------------------------- the tests
@pytest.mark.parametrize("case", CASES)
def test_parameters_after_two_batches_match_golden(tmp_path, case):
    """Checksums bitwise (up to float64 summation order) on a machine type with a recording,
    elsewhere within ``CROSS_MACHINE_RTOL`` of the nearest recording; and the run's logged metrics
    within their tolerances on every machine type."""
    summary = train(case_config(case), tmp_path)
    state = torch.load(summary.get("checkpoint") or tmp_path / "checkpoints" / "last.pt", weights_only=True)
    got = _checksum(state["models"])
    here = RECORDINGS.get(numerics_signature(), {})
    # a recording of this case on this machine type: bitwise-equal parameters give equal float64
    # sums, so allow only summation-order rounding; else the nearest recording of another type
    if case in here:
        candidates, rel = [here[case]], 1e-12
    else:
        candidates, rel = [r[case] for r in RECORDINGS.values() if case in r], CROSS_MACHINE_RTOL
    assert candidates, f"{case}: no checksum recording on any machine type"

    def matches(golden: dict) -> bool:
        return set(got) == set(golden) and all(
            got[g][0] == pytest.approx(t, rel=rel, abs=1e-12) and got[g][1] == pytest.approx(a, rel=rel)
            for g, (t, a) in golden.items())

    assert any(matches(golden) for golden in candidates), (
        f"{case} on {numerics_signature()!r}: {got} matches no recording (rel {rel}): {candidates}")
    _assert_metrics(case, logged_metrics(tmp_path))


@pytest.mark.parametrize("case", sorted(c for c in METRIC_CASES if c not in SEED_GROUP_CASES[1:]))
def test_logged_metrics_after_two_batches_match_golden(tmp_path, case):
    """The defaults of ``algo=tg_ppo``, the ``ACTIVE`` cases and each thesis preset (two tiny batches)."""
    cfg = case_config(case)
    if case.startswith("thesis_"):  # the preset is what is trained (TINY only shrinks the budget)
        name = case.split("-")[0]
        assert cfg.env.name == ("cartpole" if "cartpole" in name else "hopper")
        assert cfg.env.noise.distribution == ("uniform" if case.endswith("-uniform") else "gaussian")
    train(cfg, tmp_path)
    _assert_metrics(case, logged_metrics(tmp_path))


def test_each_seed_of_a_group_matches_its_single_run_golden(tmp_path):
    """``num_seeds=2``: each seed's logged metrics within the tolerances of its own single run's."""
    case, seeds = SEED_GROUP
    summary = train(case_config(case, (f"num_seeds={seeds}",)), tmp_path)
    dirs = [Path(r["output_dir"]) for r in summary["runs"]]
    assert len(dirs) == seeds and len(set(dirs)) == seeds
    for golden_case, run_dir in zip(SEED_GROUP_CASES, dirs):
        _assert_metrics(golden_case, logged_metrics(run_dir))


#: ``field -> value x (1 + 1e-3)`` of every coefficient of the two players' objectives (and their
#: optimisers) that the ``ACTIVE`` cases exercise within two batches; see the test for the rest
SMALL_CHANGES = {
    "algo.gamma": 0.99 * 1.001, "algo.lmbda": 0.95 * 1.001, "algo.clip_epsilon": 0.2 * 1.001,
    "algo.entropy_coeff": 0.01 * 1.001, "algo.critic_coeff": 0.25 * 1.001, "optim.lr": 0.003 * 1.001,
    "adversary.lr": 0.03 * 1.001, "adversary.beta": 1.001, "adversary.clip_epsilon": 0.2 * 1.001,
    "adversary.kl_target": 0.1 * 1.001, "adversary.kl_lr": 0.1 * 1.001,
}


@pytest.mark.slow
@pytest.mark.parametrize("field", sorted(SMALL_CHANGES))
@pytest.mark.parametrize("case", ["active-hopper", "active-cartpole"])
def test_a_small_change_to_a_coefficient_fails(tmp_path, case, field):
    """A 1e-3 relative change to a coefficient moves some logged metric by more than twice its
    tolerance: the goldens fail on it on every machine type whose rounding is within the tolerance.

    ``adversary.beta`` is the KL budget's starting value here; the dual steps move ``log beta`` by
    amounts that do not depend on it, so it scales the KL weight of every step by 1.001. Not
    exercised by two tiny batches: ``algo.clip_value`` (the value clip of 0.2 is not reached),
    ``adversary.state_ratio_clip`` (the state weights stay far below 10). Not a coefficient of an
    objective: ``optim.max_grad_norm`` (when every step is clipped, as on Hopper here, Adam's step
    does not depend on the gradient's scale: measured 0.6 tolerances).
    """
    cfg = case_config(case, (f"{field}={SMALL_CHANGES[field]!r}",))
    train(cfg, tmp_path)
    golden = load_metric_goldens()[case]
    got = logged_metrics(tmp_path)
    worst = max(abs(v - g) / max(t, 1e-300) for name, batches in golden.items()
                for v, (g, t, *_) in zip(got[name], batches))
    assert worst > 2, f"{field} x 1.001 moves no metric of {case} by more than 2 tolerances ({worst:.2f})"
