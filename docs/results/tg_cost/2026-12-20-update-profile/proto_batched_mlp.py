"""Prototype (not in the package): the three 64-64 tanh MLPs of a TG-PPO minibatch (policy 11->3,
value 11->1, adversary 14->54, 64 rows) as three nn.Sequential calls vs one stacked bmm pass
(inputs zero-padded to 14, outputs to 54). CPU us per fwd+bwd of sum of outputs (minima)."""
import time
import torch
from torch import nn
torch.set_num_threads(1)
now = time.thread_time_ns
def m(fn, chunks=15, calls=100):
    for _ in range(10): fn()
    b = 1e18
    for _ in range(chunks):
        t = now()
        for _ in range(calls): fn()
        b = min(b, (now() - t) / calls / 1e3)
    return b
torch.manual_seed(0)
n = 64
mk = lambda i, o: nn.Sequential(nn.Linear(i, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, o))
nets = [mk(11, 3), mk(11, 1), mk(14, 54)]
xo = torch.randn(n, 11); xa = torch.randn(n, 14)
def three():
    return nets[0](xo).sum() + nets[1](xo).sum() + nets[2](xa).sum()
W1 = torch.randn(3, 14, 64, requires_grad=True); b1 = torch.randn(3, 1, 64, requires_grad=True)
W2 = torch.randn(3, 64, 64, requires_grad=True); b2 = torch.randn(3, 1, 64, requires_grad=True)
W3 = torch.randn(3, 64, 54, requires_grad=True); b3 = torch.randn(3, 1, 54, requires_grad=True)
X = torch.zeros(3, n, 14); X[0, :, :11] = xo; X[1, :, :11] = xo; X[2] = xa
def stacked():
    h = torch.tanh(torch.baddbmm(b1, X, W1))
    h = torch.tanh(torch.baddbmm(b2, h, W2))
    return torch.baddbmm(b3, h, W3).sum()
for rep in range(2):
    print("three MLPs fwd", round(m(three), 1), "fwd+bwd", round(m(lambda: three().backward()), 1))
    print("stacked   fwd", round(m(stacked), 1), "fwd+bwd", round(m(lambda: stacked().backward()), 1))
