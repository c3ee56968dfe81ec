"""The training config that the seed-batching benchmarks time, in one place.

``seed_batching.py``, ``seed_ratio_inprocess.py`` and ``seed_ratio_lockstep.py`` compare their ratios
with one another, so they must time the same run: the env's and algo's defaults at
``frames_per_batch`` frames per batch, no logger, no progress bar, and evaluation and checkpoints
pushed beyond the budget.

Examples:
    >>> group_overrides("hopper", "ppo", 2048, batches=3, num_seeds=8)[:3]
    ['env=hopper', 'algo=ppo', 'collector.frames_per_batch=2048']
"""

from __future__ import annotations


def group_overrides(env: str, algo: str, frames_per_batch: int, *, batches: int, num_seeds: int) -> list[str]:
    """Hydra overrides of a ``num_seeds``-seed run (1: the single run) with a budget of ``batches`` batches."""
    return [f"env={env}", f"algo={algo}", f"collector.frames_per_batch={frames_per_batch}",
            f"collector.total_frames={frames_per_batch * batches}", "logger=none", "logger.progress_bar=false",
            "eval.episodes=1", "eval.max_steps=10", "eval.interval=1000000000",
            "checkpoint_interval=1000000000", f"num_seeds={num_seeds}"]
