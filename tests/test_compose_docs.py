"""docs/compose.md: the quoted programs are the files under examples/, and every one of them runs.

The page includes files between ``<!-- include: PATH -->`` and ``<!-- end include -->`` markers. After
editing an example, refresh the page with ``python tests/test_compose_docs.py --update``.
"""

from __future__ import annotations

import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "compose.md"
INCLUDE = re.compile(r"<!-- include: (?P<path>\S+) -->\n```(?P<lang>\w*)\n(?P<body>.*?)```\n<!-- end include -->",
                     re.S)
PROGRAMS = ["examples/tg_ppo_minimal.py", "examples/torchrl_ppo_trainer.py",
            "examples/torchrl_config/config.yaml", "examples/torchrl_config/train.py",
            "examples/custom_simulator.py"]


def _render(text: str) -> str:
    def block(m):
        body = (ROOT / m["path"]).read_text()
        return f"<!-- include: {m['path']} -->\n```{m['lang']}\n{body}```\n<!-- end include -->"

    return INCLUDE.sub(block, text)


def test_page_quotes_every_program_as_it_is():
    text = PAGE.read_text()
    included = [m["path"] for m in INCLUDE.finditer(text)]
    assert included == PROGRAMS
    for m in INCLUDE.finditer(text):
        assert m["body"] == (ROOT / m["path"]).read_text(), (
            f"docs/compose.md quotes an outdated {m['path']}: run python tests/test_compose_docs.py --update"
        )


def test_every_program_is_run_by_a_test():
    runners = {  # program -> the test file that runs it with a tiny budget
        "examples/tg_ppo_minimal.py": "tests/test_examples.py",
        "examples/torchrl_ppo_trainer.py": "tests/test_torchrl_trainer.py",
        "examples/torchrl_config": "tests/test_torchrl_configs.py",
        "examples/torchrl_config/train.py": "tests/test_compose_docs.py",
        "examples/custom_simulator.py": "tests/test_compose_docs.py",
    }
    for program, test in runners.items():
        parts = Path(program).parts[1:]  # the test refers to it by its path below examples/
        text = (ROOT / test).read_text()
        assert all(f'"{p}"' in text for p in parts), (program, test)


def test_custom_simulator_program_trains():
    pytest.importorskip("gymnasium")
    from torchrl_tg.envs import registered_simulators, unregister_simulator

    ns = runpy.run_path(str(ROOT / "examples" / "custom_simulator.py"))
    try:
        assert "Pendulum-v1" in registered_simulators()
        log = ns["main"](frames=256, batch=128, beta=0.01)
        assert log["kl"] > 0
    finally:
        unregister_simulator("Pendulum-v1")


def test_config_program_runs_from_the_command_line(tmp_path):
    pytest.importorskip("gymnasium")
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "torchrl_config" / "train.py"), "frames_per_batch=128",
         "total_frames=256", "replay_buffer.batch_size=64", "trainer.num_epochs=1",
         "networks.policy_network.num_cells=[16]", "networks.value_network.num_cells=[16]",
         "models.adversary_model.hidden_sizes=[16]", f"hydra.run.dir={tmp_path}"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("ratio_mean") == 2  # one report per batch


if __name__ == "__main__":
    if sys.argv[1:] == ["--update"]:
        PAGE.write_text(_render(PAGE.read_text()))
        print(f"updated {PAGE}")
