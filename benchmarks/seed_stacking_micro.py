"""How to stack S seeds' networks: torch.func.vmap over the existing modules, hand-written baddbmm, or a loop.

One minibatch step (forward, backward, fused Adam) of S actor (11-64-64-3), critic (11-64-64-1) and
adversary (14-64-64-54) MLPs on 64-sample minibatches, one torch thread, three ways:

- ``loop``: S ordinary ``nn.Sequential`` modules called one after the other (S runs in one process);
- ``vmap``: ``torch.func.stack_module_state`` + ``functional_call`` + ``vmap`` over one module;
- ``baddbmm``: stacked ``[S, in, out]`` weights with ``torch.baddbmm`` (``shared/notes/seed_batching_bench.py``).

Interleaved repetitions; prints the ratios to ``loop`` at the same S (the machine is shared: only
ratios carry over). ``python benchmarks/seed_stacking_micro.py [reps]``
"""

import copy
import json
import statistics
import sys
import time

import torch
from torch import nn
from torch.func import functional_call, stack_module_state, vmap


def mlp(i: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, o))


SHAPES = {"actor": (11, 3), "critic": (11, 1), "adv": (14, 54)}


def make(S: int) -> dict[str, list[nn.Module]]:
    return {k: [mlp(i, o) for _ in range(S)] for k, (i, o) in SHAPES.items()}


def inputs(S: int) -> dict[str, torch.Tensor]:
    return {k: torch.randn(S, 64, i) for k, (i, _) in SHAPES.items()}


def loss_fn(ya: torch.Tensor, yc: torch.Tensor, yd: torch.Tensor) -> torch.Tensor:
    return ya.pow(2).mean() + yc.pow(2).mean() + yd.logsumexp(-1).mean()


def setup_loop(S: int):
    nets, x = make(S), inputs(S)
    opt = torch.optim.Adam([p for v in nets.values() for m in v for p in m.parameters()], lr=3e-4, fused=True)

    def step() -> None:
        total = sum(loss_fn(*(nets[k][s](x[k][s]) for k in SHAPES)) for s in range(S))
        opt.zero_grad()
        total.backward()
        opt.step()

    return step


def setup_vmap(S: int):
    nets, x = make(S), inputs(S)
    base = {k: copy.deepcopy(v[0]).to("meta") for k, v in nets.items()}
    params = {k: {n: t.detach().requires_grad_() for n, t in stack_module_state(v)[0].items()}
              for k, v in nets.items()}
    opt = torch.optim.Adam([t for d in params.values() for t in d.values()], lr=3e-4, fused=True)

    def per_seed(pa, pc, pd, xa, xc, xd):
        return loss_fn(functional_call(base["actor"], pa, (xa,)), functional_call(base["critic"], pc, (xc,)),
                       functional_call(base["adv"], pd, (xd,)))

    f = vmap(per_seed)

    def step() -> None:
        total = f(params["actor"], params["critic"], params["adv"], x["actor"], x["critic"], x["adv"]).sum()
        opt.zero_grad()
        total.backward()
        opt.step()

    return step


def setup_bmm(S: int):
    nets, x = make(S), inputs(S)
    params = {}
    for k, v in nets.items():
        ps = []
        for j in (0, 2, 4):
            ps.append(torch.stack([m[j].weight.detach().t() for m in v]).requires_grad_())
            ps.append(torch.stack([m[j].bias.detach().unsqueeze(0) for m in v]).requires_grad_())
        params[k] = ps
    opt = torch.optim.Adam([t for ps in params.values() for t in ps], lr=3e-4, fused=True)

    def fwd(ps, h):
        for j in range(0, 6, 2):
            h = torch.baddbmm(ps[j + 1], h, ps[j])
            if j < 4:
                h = torch.tanh(h)
        return h

    def step() -> None:
        ya, yc, yd = (fwd(params[k], x[k]) for k in SHAPES)
        total = (ya.pow(2).mean((1, 2)) + yc.pow(2).mean((1, 2)) + yd.logsumexp(-1).mean(1)).sum()
        opt.zero_grad()
        total.backward()
        opt.step()

    return step


def main(reps: int = 5) -> dict[str, float]:
    torch.set_num_threads(1)
    seeds, kinds = [1, 4, 8, 16], {"loop": setup_loop, "vmap": setup_vmap, "baddbmm": setup_bmm}
    steps = {(k, S): f(S) for k, f in kinds.items() for S in seeds}
    for st in steps.values():
        for _ in range(5):
            st()
    times: dict = {key: [] for key in steps}
    for _ in range(reps):
        for key, st in steps.items():  # interleaved
            t = time.perf_counter()
            for _ in range(20):
                st()
            times[key].append((time.perf_counter() - t) / 20)
    res = {f"{k}/S={S}": statistics.median(v) * 1e3 for (k, S), v in times.items()}
    for S in seeds:
        loop = res[f"loop/S={S}"]
        print(f"S={S:2d}: vmap/loop {res[f'vmap/S={S}'] / loop:.2f}, baddbmm/loop {res[f'baddbmm/S={S}'] / loop:.2f}, "
              f"loop per seed / loop at S=1 {loop / S / res['loop/S=1']:.2f}")
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
