"""Same-bits micro-variants of the adversary head (2026-12-20 update profile): gather vs one-hot, the surrogate with its theta-free factor precomputed. Prints CPU us per call (minima) and whether values and gradients are bitwise equal."""
import torch, time
torch.set_num_threads(1)
now = time.thread_time_ns
def m(fn, chunks=15, calls=200):
    for _ in range(20): fn()
    b = 1e18
    for _ in range(chunks):
        t = now()
        for _ in range(calls): fn()
        b = min(b, (now()-t)/calls/1e3)
    return b
torch.manual_seed(0)
logits = torch.randn(64, 6, 9, requires_grad=True)
cells = torch.randint(0, 9, (64, 6)); off = torch.randn(64, 6)
onehot = torch.nn.functional.one_hot(cells, 9).to(torch.float32)
cu = cells.unsqueeze(-1)
def g1():
    lw = logits - torch.logsumexp(logits, -1, keepdim=True)
    return (lw.gather(-1, cells.unsqueeze(-1)).squeeze(-1) + off).sum(-1, keepdim=True)
def g2():
    lw = logits - torch.logsumexp(logits, -1, keepdim=True)
    return ((lw * onehot).sum(-1) + off).sum(-1, keepdim=True)
def g3():
    lw = logits - torch.logsumexp(logits, -1, keepdim=True)
    return (lw.gather(-1, cu).squeeze(-1) + off).sum(-1, keepdim=True)
for name, f in [("gather", g1), ("onehot", g2), ("gather_pre_unsq", g3)]:
    fw = m(f); fb = m(lambda: f().mean().backward())
    print(name, "fwd", round(fw,1), "fwd+bwd", round(fb,1))
a, b = g1(), g2()
print("fwd equal", torch.equal(a, b))
logits.grad = None; g1().square().mean().backward(); ga = logits.grad.clone()
logits.grad = None; g2().square().mean().backward(); gb = logits.grad.clone()
print("grad equal", torch.equal(ga, gb))
# surrogate precompute
w = torch.rand(64,1); psi = torch.randn(64,1); anc = torch.randn(64,1); beh = torch.randn(64,1)
lp = torch.randn(64,1, requires_grad=True); kl = torch.rand(64,1, requires_grad=True); beta = torch.tensor(1.0)
def s1():
    g = (w.detach()*psi.detach()) * (anc.detach() - beh.detach()).exp()
    r = (lp - anc.detach()).exp()
    return (torch.maximum(g*r, g*r.clamp(0.8, 1.2)) + beta * w.detach() * kl).mean()
gpre = (w*psi)*(anc-beh).exp()
def s2():
    r = (lp - anc).exp()
    return (torch.maximum(gpre*r, gpre*r.clamp(0.8, 1.2)) + beta * w * kl).mean()
print("surrogate fwd", m(s1), "pre", m(s2))
print("surrogate fb", m(lambda: s1().backward()), "pre", m(lambda: s2().backward()))
