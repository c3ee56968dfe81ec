import sys, time, tempfile
from pathlib import Path
import torch
torch.set_num_threads(1)
from torchrl_tg.evaluation import EvaluationConfig
from torchrl_tg.evaluation.evaluate import evaluate
with tempfile.TemporaryDirectory() as tmp:
    cfg = EvaluationConfig(episodes=int(sys.argv[2]), noise=["gaussian"], stds=[0.01], seed=12345)
    t, c = time.perf_counter(), time.process_time()
    evaluate(Path(sys.argv[1]), cfg, out=Path(tmp) / "out", log=lambda _: None, group=True)
    print("EVAL wall", time.perf_counter() - t, "cpu", time.process_time() - c)
