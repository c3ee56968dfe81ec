"""The adversary network through nn.Sequential vs an F.linear/tanh plan: bitwise check and CPU us. Run from the repo root."""
import sys, warnings, torch, time
sys.path.insert(0, "benchmarks"); sys.path.insert(0, ".")
warnings.filterwarnings("ignore")
import torch.nn.functional as F
import update_split as us
trainer, batch = us._build("tg_ppo", "hopper", "1x2048")
obj = trainer.updater.objective; adv = obj.adversary
print(adv.network)
data = trainer.updater.gather(batch.reshape(-1)); idx = torch.randperm(2048)[:64]
x = data["adversary_input"][idx]
net = adv.network
def lean(x):
    for m in net:
        x = F.linear(x, m.weight, m.bias) if isinstance(m, torch.nn.Linear) else m.forward(x)
    return x
with torch.no_grad():
    for p in net.parameters(): p.add_(torch.randn_like(p) * 0.1)
print("equal fwd", torch.equal(net(x), lean(x)))
net.zero_grad(); net(x).square().sum().backward(); g1 = [p.grad.clone() for p in net.parameters()]
net.zero_grad(); lean(x).square().sum().backward(); g2 = [p.grad.clone() for p in net.parameters()]
print("equal grad", all(torch.equal(a, b) for a, b in zip(g1, g2)))
for r in range(2):
    print("module fwd", us._min_us(lambda: net(x), 15, 200), "lean fwd", us._min_us(lambda: lean(x), 15, 200))
    print("module fb", us._min_us(lambda: net(x).sum().backward(), 15, 100), "lean fb", us._min_us(lambda: lean(x).sum().backward(), 15, 100))
names = [k for k, v in data.items() if k not in obj.per_batch_keys]
print(names)
print("rows all keys", us._min_us(lambda: [data[k][idx] for k in names], 15, 200))
