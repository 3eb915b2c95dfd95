"""GPU diagnostics for the template fit (torch only): brute-force nearest neighbours by cdist mode, and
whether a whole Adam step (capturable, tensor learning rate) replays as one CUDA graph.

    python3 bench/gpu/diag_fit_torch.py
"""

import time

import torch

dev = "cuda"
print("torch", torch.__version__, torch.cuda.get_device_name())
g = torch.Generator(device=dev).manual_seed(0)
for q, r in ((3000, 6000), (3000, 20000)):
    a = torch.rand(q, 3, device=dev, dtype=torch.float64, generator=g)
    b = torch.rand(r, 3, device=dev, dtype=torch.float64, generator=g)
    out = {}
    for mode in ("donot_use_mm_for_euclid_dist", "use_mm_for_euclid_dist"):
        def nn():
            return torch.cat([torch.cdist(a[i:i + 2048], b, compute_mode=mode).argmin(1) for i in range(0, q, 2048)])
        nn(); torch.cuda.synchronize()
        t = time.perf_counter()
        for _ in range(20):
            idx = nn()
        torch.cuda.synchronize()
        out[mode] = idx
        print(f"cdist {q}x{r} {mode}: {1e3 * (time.perf_counter() - t) / 20:.3f} ms")
    print("  argmin equal:", bool((out["use_mm_for_euclid_dist"] == out["donot_use_mm_for_euclid_dist"]).all()))

# A toy step of the fit's shape: forward, backward, masked grad, Adam with tensor lr, captured once.
w = torch.zeros(31, 3, device=dev, dtype=torch.float64, requires_grad=True)
x = torch.rand(3000, 3, device=dev, dtype=torch.float64)
lr = torch.tensor(0.03, device=dev, dtype=torch.float64)
opt = torch.optim.Adam([w], lr=lr, capturable=True)
mask = torch.ones(31, 1, device=dev, dtype=torch.float64)


def step():
    loss = ((x[:, None, :] - w[None]) ** 2).sum(-1).min(1).values.mean()
    loss.backward()
    w.grad *= mask
    opt.step()
    return loss


s = torch.cuda.Stream()
s.wait_stream(torch.cuda.current_stream())
with torch.cuda.stream(s):
    for _ in range(3):
        opt.zero_grad(set_to_none=True)
        step()
torch.cuda.current_stream().wait_stream(s)
graph = torch.cuda.CUDAGraph()
opt.zero_grad(set_to_none=True)
with torch.cuda.graph(graph):
    static_loss = step()
for k in range(10):
    lr.fill_(0.03 * (1 - k / 10))
    graph.replay()
torch.cuda.synchronize()
print("graph replay ok, loss", float(static_loss), "w[0]", w[0].tolist())
