"""Whole-update CPU us per minibatch step: PPO, TG-PPO, TG-PPO with adversary.update_every=2 (Hopper, 1 x 2048, one batch each, 3 alternating reps). Run from the repo root."""
import sys, warnings, torch, time, tempfile
sys.path.insert(0, ".")
warnings.filterwarnings("ignore")
from torchrl_tg.training.build import from_config
from torchrl_tg.training.config import compose_config
now = time.thread_time_ns
built = {}
for name, extra in [("ppo", ["algo=ppo"]), ("tg", ["algo=tg_ppo"]), ("tg_ue2", ["algo=tg_ppo", "adversary.update_every=2"])]:
    cfg = compose_config(["env=hopper", *extra, "logger=none", "logger.progress_bar=false", "eval.interval=100000000"])
    tr, _ = from_config(cfg, tempfile.mkdtemp()); torch.set_num_threads(1)
    b = tr.collect(); b = tr.updater.collected(tr, b); b = tr.updater.prepare(tr, b)
    built[name] = (tr, b)
res = {k: [] for k in built}
for rep in range(3):
    for k in (list(built) if rep % 2 == 0 else list(reversed(built))):
        tr, b = built[k]; c = b.clone(); t = now(); tr.updater.update(tr, c); res[k].append((now() - t) / 320e3)
print({k: [round(x) for x in v] for k, v in res.items()}, {k: round(min(v)) for k, v in res.items()})
