"""One lockstep step of 20 HOG LSTM-64 models (B 10): batches like SynthMAD's (lengths 70-110, rows scattered
through a 56 525-row frame tensor) vs the fixed-size step of ``loso_speed.py --micro`` (T 100, contiguous rows),
interleaved, medians of 12. ``python benchmarks/lockstep_real_step.py`` (about 30 s); figures in RESULTS.md."""
import time, numpy as np, torch
from manipred.models import lockstep
from manipred.models.network import ManipulationNet
from manipred.models.stacked import Rows, stacked_forward, stacked_loss
torch.manual_seed(0); rng=np.random.default_rng(0)
D,H,N,B=1764,64,20,10
net = ManipulationNet(D, 5, 4, {"name": "lstm", "hidden": H, "proj": 64}, {"action":"action"})
P = {n: torch.stack([p.detach()] * N).requires_grad_(True) for n, p in net.named_parameters()}
hd = dict(net.heads.items())
adam = lockstep._optimizer(P, {"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.0, "decoupled": False})
X=torch.randn(56525, D)
def make(real):
    if real:
        ln=rng.integers(70,111,size=(N,B)); off=rng.integers(1,56525-110,size=(N,B)); T=int(ln.max())
    else:
        ln=np.full((N,B),100); T=100; off=np.array([[(n*B+k)*100 for k in range(B)] for n in range(N)])+1
    mask=torch.arange(T)[None,None]<torch.from_numpy(ln)[:,:,None]
    return {"features": Rows(X, off.tolist(), ln.tolist(), T), "class_mask": torch.ones(N,B,5,dtype=torch.bool),
            "mask": mask, "target": torch.randint(0,5,(N,B)), "forces": torch.rand(N,B,T,4), "has_forces": torch.ones(N,B,dtype=torch.bool)}
def step(sb):
    out = stacked_forward("lstm", hd, P, sb["features"], sb["class_mask"]); loss = stacked_loss(hd, out, sb)
    adam.zero_grad(set_to_none=True); loss.sum().backward(); adam.step()
res={True:[],False:[]}
for r in (True,False): step(make(r))
for i in range(12):
    for r in (True,False):
        sb=make(r); t=time.perf_counter(); step(sb); res[r].append(time.perf_counter()-t)
for r in res: print("real-like" if r else "fixed T100 contiguous", f"{np.median(res[r])*1e3:.0f} ms")
