"""Prototype (not in the package): the adversary's head logits -> mean loss_adversary as one autograd
node with the closed-form gradient, against the current chain of ops. CPU us per fwd+bwd (minima),
[64, 6, 9] logits; prints max |difference| of loss and gradient (bits differ: different arithmetic)."""
import time
import torch
torch.set_num_threads(1)
now = time.thread_time_ns
def m(fn, chunks=15, calls=200):
    for _ in range(20): fn()
    b = 1e18
    for _ in range(chunks):
        t = now()
        for _ in range(calls): fn()
        b = min(b, (now() - t) / calls / 1e3)
    return b
torch.manual_seed(0)
n, D, K, eps = 64, 6, 9, 0.2
z = (0.3 * torch.randn(n, D, K)).requires_grad_()
cells = torch.randint(0, K, (n, D)); off = torch.randn(n, D) * 0.1
nom = torch.log_softmax(torch.randn(K), -1)
w = torch.rand(n, 1); psi = torch.randn(n, 1); beh = torch.randn(n, 1) * 0.1
anchor = ((z.detach() - z.detach().logsumexp(-1, keepdim=True)).gather(-1, cells.unsqueeze(-1)).squeeze(-1) + off).sum(-1, keepdim=True) + 0.05 * torch.randn(n, 1)
beta = torch.tensor(0.7)

def current():
    lw = z - torch.logsumexp(z, -1, keepdim=True)
    lr = (lw.gather(-1, cells.unsqueeze(-1)).squeeze(-1) + off).sum(-1, keepdim=True)
    kl = (lw.exp() * (lw - nom)).sum((-1, -2)).unsqueeze(-1)
    g = (w * psi) * (anchor - beh).exp()
    r = (lr - anchor).exp()
    loss = torch.maximum(g * r, g * r.clamp(1 - eps, 1 + eps)) + beta * w * kl
    return loss.mean()

cu = cells.unsqueeze(-1)
onehot = torch.nn.functional.one_hot(cells, K).to(z.dtype)
g_pre = (w * psi) * (anchor - beh).exp()
bw = beta * w

class Head(torch.autograd.Function):
    @staticmethod
    def forward(ctx, z):
        lw = z - torch.logsumexp(z, -1, keepdim=True)
        p = lw.exp()
        d = lw - nom
        kl_d = (p * d).sum(-1, keepdim=True)            # [n, D, 1]
        lr = (lw.gather(-1, cu).squeeze(-1) + off).sum(-1, keepdim=True)
        r = (lr - anchor).exp()
        a, b = g_pre * r, g_pre * r.clamp(1 - eps, 1 + eps)
        loss = torch.maximum(a, b) + bw * kl_d.sum(1)
        # d score / d log_ratio: g r where the unclipped term is the max (ties: both terms pass inside the bounds)
        inside = (r >= 1 - eps) & (r <= 1 + eps)
        coef = torch.where((a >= b) | inside, a, torch.zeros_like(a))
        ctx.save_for_backward(p, d, kl_d, coef)
        return loss.mean()
    @staticmethod
    def backward(ctx, go):
        p, d, kl_d, coef = ctx.saved_tensors
        s = go / p.shape[0]
        grad = (coef.unsqueeze(-1) * (onehot - p) + bw.unsqueeze(-1) * p * (d - kl_d)) * s
        return grad

for rep in range(2):
    print("current fwd", round(m(current), 1), "fwd+bwd", round(m(lambda: current().backward()), 1))
    print("fused   fwd", round(m(lambda: Head.apply(z)), 1), "fwd+bwd", round(m(lambda: Head.apply(z).backward()), 1))
z.grad = None; l1 = current(); l1.backward(); g1 = z.grad.clone()
z.grad = None; l2 = Head.apply(z); l2.backward(); g2 = z.grad.clone()
print("loss diff", float((l1 - l2).abs()), "grad max abs diff", float((g1 - g2).abs().max()), "grad max", float(g1.abs().max()))
