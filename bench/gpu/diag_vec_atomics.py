"""Diagnostic (issue 14): does P2G's scatter pay for sm_90's vector atomics?

P2G adds 7 floats per stencil node (mass, momentum, kinematic momentum) as 7 scalar atomics. Hopper (sm_90) has
``atomicAdd(float4*, float4)``: the same sums as 2 vector atomics per node if mass and momentum sit side by side
(one ``vec4`` per node and grid). This times the two scatters (and each split over 3 threads per particle, one
per x offset of the stencil) on a prepared scene's particles, as they are stored, and checks that the vector
scatter's sums equal the scalar one's; the vector scatter also with smaller blocks (a small scene's 256-thread
blocks fill only some of the multiprocessors).

    python3 bench/gpu/diag_vec_atomics.py bench/scene_ag_n1.npz [more scenes] [--device cuda:0] [--repeat 50]

Reads numpy, warp and the solver's kernels (``sim._kernels``; the repository on ``PYTHONPATH``, as the GPU batch
sets it): the GPU image has what it needs. On a device below sm_90 (and on the CPU) ``add_node`` falls back to
per-component atomics, so the two kernels should time alike there (the CPU gains from the layout's locality).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

from sim._kernels.transfer import add_node, stencil  # the solver's: vector atomic on sm_90, the B-spline stencil

wp.set_module_options({"enable_backward": False})


@wp.kernel
def scatter(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), vk: wp.array(dtype=wp.vec3),
            m: wp.array(dtype=float), origin: wp.vec3, inv_dx: float, split: int, vector: int,
            mass: wp.array4d(dtype=float), momentum: wp.array4d(dtype=wp.vec3), kinematic_momentum: wp.array4d(dtype=wp.vec3),
            node: wp.array4d(dtype=wp.vec4), kinematic_node: wp.array4d(dtype=wp.vec4)):
    """P2G's scatter of mass, momentum and kinematic momentum: 7 scalar atomics per node into three arrays, or
    (``vector``) 2 vector ones into ``vec4`` nodes; ``split`` threads a particle, each a third of the x offsets
    when 3."""
    p = wp.tid() // split
    base, fx, w = stencil(x[p], origin, inv_dx)
    mp = m[p]
    q = mp * v[p]
    qk = mp * vk[p]
    for ai in range(3 // split):
        a = wp.tid() % split + ai * split
        for b in range(3):
            for c in range(3):
                weight = w[a, 0] * w[b, 1] * w[c, 2]
                i, j, k = base[0] + a, base[1] + b, base[2] + c
                if vector != 0:
                    add_node(node, 0, i, j, k, weight * wp.vec4(q[0], q[1], q[2], mp))
                    add_node(kinematic_node, 0, i, j, k, weight * wp.vec4(qk[0], qk[1], qk[2], 0.0))
                else:
                    wp.atomic_add(momentum, 0, i, j, k, weight * q)
                    wp.atomic_add(mass, 0, i, j, k, weight * mp)
                    wp.atomic_add(kinematic_momentum, 0, i, j, k, weight * qk)


def time_launches(device, launch, repeat: int) -> float:
    """ms per launch: ``repeat`` launches captured in one graph where the device can, after one warm-up."""
    launch()
    wp.synchronize_device(device)
    if device.is_cuda:
        with wp.ScopedCapture(device=device) as cap:
            for _ in range(repeat):
                launch()
        wp.capture_launch(cap.graph)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        wp.capture_launch(cap.graph)
        wp.synchronize_device(device)
        return (time.perf_counter() - t0) * 1e3 / repeat
    t0 = time.perf_counter()
    for _ in range(repeat):
        launch()
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) * 1e3 / repeat


def run_scene(path: str, device, repeat: int) -> dict:
    data = np.load(path, allow_pickle=True)
    meta = json.loads(str(data["meta"]))
    grid = meta["grid"]
    x_np = data["particles.positions"].astype(np.float32)
    n = len(x_np)
    v_np = data["particles.velocities"].astype(np.float32)
    rng = np.random.default_rng(0)
    vk_np = (v_np + rng.normal(0.0, 0.1, v_np.shape)).astype(np.float32)  # any field; the time does not depend on it
    m_np = (data["particles.volumes"] * data["particles.densities"]).astype(np.float32)
    shape = (1, *grid["shape"])
    origin, inv_dx = wp.vec3(*grid["origin"]), 1.0 / grid["dx"]
    x, v, vk, m = (wp.array(a, dtype=dt, device=device) for a, dt in
                   ((x_np, wp.vec3), (v_np, wp.vec3), (vk_np, wp.vec3), (m_np, float)))
    mass = wp.zeros(shape, dtype=float, device=device)
    momentum = wp.zeros(shape, dtype=wp.vec3, device=device)
    kmom = wp.zeros(shape, dtype=wp.vec3, device=device)
    node = wp.zeros(shape, dtype=wp.vec4, device=device)
    knode = wp.zeros(shape, dtype=wp.vec4, device=device)

    def launcher(vec: int):
        return lambda split, block=256: lambda: wp.launch(
            scatter, n * split, inputs=[x, v, vk, m, origin, inv_dx, split, vec, mass, momentum, kmom, node, knode],
            device=device, block_dim=block)

    scalar, vector = launcher(0), launcher(1)

    # the sums first (one launch each from zero)
    scalar(1)()
    vector(1)()
    got = node.numpy()[0].reshape(-1, 4)
    err_mass = float(np.abs(got[:, 3] - mass.numpy()[0].ravel()).max() / max(np.abs(mass.numpy()).max(), 1e-30))
    err_mom = float(np.abs(got[:, :3] - momentum.numpy()[0].reshape(-1, 3)).max() / max(np.abs(momentum.numpy()).max(), 1e-30))
    err_kin = float(np.abs(knode.numpy()[0].reshape(-1, 4)[:, :3] - kmom.numpy()[0].reshape(-1, 3)).max()
                    / max(np.abs(kmom.numpy()).max(), 1e-30))
    out = {"scene": path, "particles": n, "grid": grid["shape"], "relative_error": {"mass": err_mass, "momentum": err_mom,
                                                                                  "kinematic_momentum": err_kin}}
    times = {}
    for rnd in range(2):  # alternated
        for name, launch in (("scalar", scalar(1)), ("vec4", vector(1)), ("scalar_split3", scalar(3)), ("vec4_split3", vector(3)),
                             ("vec4_block128", vector(1, 128)), ("vec4_block64", vector(1, 64)), ("vec4_block32", vector(1, 32))):
            times.setdefault(name, []).append(round(time_launches(device, launch, repeat), 4))
    out["ms_per_scatter"] = times
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="+")
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    wp.init()
    device = wp.get_device(args.device)
    results = []
    for path in args.scenes:
        r = run_scene(path, device, args.repeat)
        print(json.dumps(r), flush=True)
        results.append(r)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": device.name, "arch": getattr(device, "arch", None), "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
