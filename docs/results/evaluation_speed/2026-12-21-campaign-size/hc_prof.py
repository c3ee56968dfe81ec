import sys, time, tempfile
from pathlib import Path
sys.path.insert(0, "/work/main/benchmarks")
import torch
torch.set_num_threads(1)
import evaluation_speed as b
from torchrl_tg.evaluation import EvaluationConfig
from torchrl_tg.evaluation.evaluate import evaluate
with tempfile.TemporaryDirectory() as tmp:
    runs = b.untrained_runs("halfcheetah_v4", Path(tmp) / "hc", seeds=range(15))
    cfg = EvaluationConfig(episodes=int(sys.argv[1]), noise=["gaussian"], stds=[0.01], seed=12345)
    t, c = time.perf_counter(), time.process_time()
    evaluate(runs, cfg, out=Path(tmp) / "out", log=lambda _: None, group=True)
    print("EVAL wall", time.perf_counter() - t, "cpu", time.process_time() - c)
