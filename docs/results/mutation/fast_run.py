"""Run mutmut's mutants inside one pytest session, one fork per mutant (for a loaded machine).

mutmut 3.10 starts a fresh ``pytest.main`` (plugin loading, collection) in every forked child; on
this 2-core machine under other developers' test runs that cost 20-80 s per mutant. This runner
uses what ``mutmut run`` prepared in ``mutants/`` (the trampolined code and ``mutmut-stats.json``,
the map from each mutated function to the subset's tests that reach it, with their durations) and
does what mutmut does for each mutant, without the restart: collect the subset once, then for each
mutant fork, activate it (``set_mutant_under_test``, the switch mutmut's trampolines read), run the
tests that reach its function, fastest first, stop at the first failure. Tests that the stats run
did not see (written later, e.g. ``tests/test_mutation_kills_*.py``) run first, all of them,
also for a mutant of a function that no test of the stats run reaches. The test that killed a
function's last killed mutant runs first for its next one (the same verdicts, found sooner).

Exit codes as mutmut records them: 1 killed, 0 survived, 33 no test reaches the function,
24 timeout (the child is killed after ``--timeout`` seconds). Results go, one JSON line per mutant,
to ``--out``; ``--merge`` writes them into the ``mutants/<file>.meta`` files, where
``summarize.py`` (and ``mutmut results``) read them.

Usage (from the directory that holds ``mutants/``; the subset's pytest arguments after ``--``)::

    OMP_NUM_THREADS=1 .venv/bin/python docs/results/mutation/fast_run.py \\
        --pattern 'torchrl_tg.objectives.tg_loss.*' --out tg_loss.jsonl -- \\
        tests/test_tg_loss.py ... -k 'not test_transition_gradient_is_unbiased_on_tabular_problem'
    .venv/bin/python docs/results/mutation/fast_run.py --merge tg_loss.jsonl
"""

from __future__ import annotations

import argparse
import fnmatch
import gc
import json
import os
import signal
import sys
import time
from pathlib import Path


def _pending(mutants: Path, patterns: list[str], redo: bool) -> list[str]:
    """Mutants matching the patterns, in the patterns' order, that have no verdict yet."""
    metas = sorted(mutants.rglob("*.py.meta"))
    codes = {}
    for meta in metas:
        codes.update(json.loads(meta.read_text())["exit_code_by_key"])
    names = []
    for pattern in patterns:
        names += [n for n, c in codes.items()
                  if fnmatch.fnmatch(n, pattern) and (c is None or redo) and n not in names]
    return names


class _Runner:
    def __init__(self, names, stats, out, timeout, control=True, warm=False):
        self.names, self.stats, self.out, self.timeout = names, stats, out, timeout
        self.control, self.warm = control, warm
        self.new_durations: dict[str, float] = {}  # the later tests' durations, from the warm-up
        self.failed: int | None = None  # the index in the run of the test that failed last

    def pytest_runtestloop(self, session):
        from _pytest.runner import runtestprotocol
        from mutmut.mutation.trampoline import set_mutant_under_test

        items = {item.nodeid: item for item in session.items}
        durations = self.stats["duration_by_test"]
        covering = self.stats["tests_by_mangled_function_name"]
        new = [item for nodeid, item in items.items() if nodeid not in durations]
        done = set()
        if self.out.exists():
            done = {json.loads(line)["name"] for line in self.out.read_text().splitlines() if line}
        if self.warm:
            self._warm(new, runtestprotocol)
        # the objects so far out of the collector's reach: a child's collection would otherwise
        # touch, and so copy, the parent's whole heap (copy-on-write after fork)
        gc.collect()
        gc.freeze()
        # control: every test passes with no mutant active (else a "kill" would mean nothing)
        if self.control:
            control = self._fork("", list(items.values()), runtestprotocol, set_mutant_under_test)
            print(f"control run (no mutant): exit code {control}", flush=True)
            if control != 0:
                raise SystemExit("the subset fails without a mutant: fix that first")
        killers: dict[str, str] = {}  # function -> the test that killed its last killed mutant
        with self.out.open("a") as f:
            for name in self.names:
                if name in done:
                    continue
                function = name.rsplit("__mutmut_", 1)[0]
                tests = sorted(
                    (t for t in covering.get(function, ()) if t in items), key=durations.get
                )
                run = new + [items[t] for t in tests]
                if self.warm:  # the later tests' durations are known from the warm-up: fastest first
                    run.sort(key=lambda item: self.new_durations.get(item.nodeid)
                             or durations.get(item.nodeid, 0.0))
                # that test first: the same tests run (all of them for a survivor), sooner stopped
                killer = next((item for item in run if item.nodeid == killers.get(function)), None)
                if killer is not None:
                    run.remove(killer)
                    run.insert(0, killer)
                t0 = time.monotonic()
                # no subset test reaches the function: the later tests still may (else 33)
                code = self._fork(name, run, runtestprotocol, set_mutant_under_test) if run else 33
                row = dict(name=name, exit_code=code, duration=round(time.monotonic() - t0, 2))
                if code == 1 and self.failed is not None:
                    killers[function] = row["killed_by"] = run[self.failed].nodeid
                f.write(json.dumps(row) + "\n")
                f.flush()
        return True


    def _warm(self, run, runtestprotocol) -> None:
        """Runs ``run`` once in this process, with no mutant: each fork then inherits the first-call
        costs (lazy imports, torch's kernels' first dispatch) instead of paying them per mutant,
        and the tests' durations are measured, so that each mutant's run is sorted fastest first.
        Every ``functools.lru_cache`` of ``torchrl_tg`` is then cleared, so no cached result of the
        real code stands in for a mutant's."""
        import functools

        t0 = time.monotonic()
        for i, item in enumerate(run):
            t = time.monotonic()
            reports = runtestprotocol(item, nextitem=run[i + 1] if i + 1 < len(run) else None, log=False)
            self.new_durations[item.nodeid] = time.monotonic() - t
            if any(r.failed for r in reports):  # as the control run would
                raise SystemExit(f"warm-up failure (no mutant): {item.nodeid}")
        cleared = 0
        for obj in gc.get_objects():
            if type(obj) is functools._lru_cache_wrapper and obj.__module__.startswith("torchrl_tg"):
                obj.cache_clear()
                cleared += 1
        print(f"warm-up: {len(run)} tests in {time.monotonic() - t0:.1f} s, {cleared} lru_caches cleared",
              flush=True)

    def _fork(self, name, run, runtestprotocol, set_mutant_under_test) -> int:
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(read)
            signal.alarm(self.timeout)
            set_mutant_under_test(name)
            for i, item in enumerate(run):
                nextitem = run[i + 1] if i + 1 < len(run) else None
                reports = runtestprotocol(item, nextitem=nextitem, log=False)
                if any(r.failed for r in reports):
                    if not name:
                        print("control failure:", item.nodeid, flush=True)
                    os.write(write, str(i).encode())  # which test failed (tried first next time)
                    os._exit(1)
            os._exit(0)
        os.close(write)
        _, status = os.waitpid(pid, 0)
        with os.fdopen(read) as pipe:
            text = pipe.read()
        self.failed = int(text) if text else None
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGALRM:
            return 24
        return os.waitstatus_to_exitcode(status)


def merge(out: Path, mutants: Path) -> None:
    results = [json.loads(line) for line in out.read_text().splitlines() if line]
    by_module = {}
    for r in results:
        module = r["name"].split(".x", 1)[0]  # torchrl_tg.objectives.value.xǁ...
        by_module.setdefault(module, []).append(r)
    for module, rows in by_module.items():
        meta = mutants / (module.replace(".", "/") + ".py.meta")
        data = json.loads(meta.read_text())
        for r in rows:
            data["exit_code_by_key"][r["name"]] = r["exit_code"]
            data.setdefault("durations_by_key", {})[r["name"]] = r["duration"]
        meta.write_text(json.dumps(data, indent=4))
        print(f"{meta}: {len(rows)} results merged")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    pytest_args = []
    if "--" in argv:
        i = argv.index("--")
        argv, pytest_args = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser()
    p.add_argument("--mutants", default="mutants")
    p.add_argument("--pattern", action="append", help="fnmatch pattern of mutant names (repeatable)")
    p.add_argument("--skip-control", action="store_true", help="skip the run with no mutant")
    p.add_argument("--warm", action="store_true",
                   help="run the later tests once unforked first (each fork inherits the warm-up)")
    p.add_argument("--out", type=Path)
    p.add_argument("--timeout", type=int, default=300)
    p.add_argument("--redo", action="store_true", help="also run mutants that have a verdict")
    p.add_argument("--merge", type=Path, help="merge this results file into mutants/*.meta")
    a = p.parse_args(argv)
    mutants = Path(a.mutants).resolve()
    if a.merge:
        merge(a.merge, mutants)
        return 0
    names = _pending(mutants, a.pattern or ["*"], a.redo)
    stats = json.loads((mutants / "mutmut-stats.json").read_text())
    out = a.out.resolve()
    print(f"{len(names)} mutants to run", flush=True)
    os.chdir(mutants)
    sys.path.insert(0, str(mutants))
    import pytest

    # --tb=no: a failure needs no traceback here (formatting one took seconds per kill under load)
    return pytest.main(["-q", "--tb=no", "-p", "no:xdist", "-p", "no:cacheprovider", "-p", "no:randomly",
                        "-m", "not slow", *pytest_args],
                       plugins=[_Runner(names, stats, out, a.timeout, not a.skip_control, a.warm)])


if __name__ == "__main__":
    sys.exit(main())
