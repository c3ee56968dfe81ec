"""The tiny training budget the end-to-end tests share (``train.run`` in seconds).

Two batches of 128 frames, 2 epochs x 4 minibatches per batch, a one-episode evaluation of at most
30 steps after each batch, no progress bar.
"""

from __future__ import annotations

TINY_RUN = [
    "collector.frames_per_batch=128",
    "collector.total_frames=256",
    "algo.num_epochs=2",
    "algo.num_minibatches=4",
    "eval.episodes=1",
    "eval.max_steps=30",
    "eval.interval=128",
    "logger.progress_bar=false",
]
