"""Diagnostic (issue 14): does P2G's scatter gain from summing a block's particles in shared memory first?

P2G adds each particle's 3x3x3 stencil to the grids with 2 global vector atomics per node (``add_node``; 54 per
particle), which we believe bounds it. Here each thread block reduces its particles' stencil bases to a window of
nodes; if the window holds at most ``CAPACITY`` nodes the block sums its particles there with shared atomics, then
adds each touched node to the grids once (2 global vector atomics per node of the window), else it scatters as P2G
does. This times that against the global scatter (``diag_vec_atomics``' vector path) on a prepared scene's
particles in three orders: as stored, Morton (``sim.solver.cell_order``), and Morton with each block's particles
interleaved so that a warp's lanes lie on different stencil bases (lanes on one base add to the same shared
addresses at once); also ``shared_rot``, the shared scatter with each lane visiting its 27 nodes from node
``lane % 27`` on (the other way to keep such lanes apart). It checks that the shared scatters give the global one's
grids (to the float rounding of the summation order), counts the blocks that fit the window and prints a line per
scene, order, block size and kernel (ms per launch, each of two alternated rounds); ``--out`` takes it all as JSON.

    python3 bench/gpu/diag_shared_p2g.py bench/scene_ag_n1.npz [more scenes] [--device cuda:0] [--repeat 50]
        [--block 128,256] [--out FILE.json]

Reads numpy, warp and the solver (``sim._kernels.transfer``, ``sim.solver.cell_order``; the repository on
``PYTHONPATH``, as the GPU batch sets it). The stored velocities are zero in the prepared scenes, so v adds a
rigid motion and vk is v turned 40 degrees about z, halved (the times do not depend on the values). All
particles go to field 0, as in ``diag_vec_atomics``. On the CPU each kernel runs once for the check and once
timed, with ``block`` cooperative lanes per block (Warp's experimental ``wp.config.enable_cpu_blocks``; off with
``--cpu-one-lane``), so the window, the shared sums (a static array) and the flush run as on CUDA.
"""

from __future__ import annotations

import argparse
import json
import os
from types import SimpleNamespace

import numpy as np
import warp as wp
from diag_vec_atomics import time_launches  # this script's folder is on sys.path when it runs

from sim._kernels.transfer import add_node, stencil
from sim.solver import cell_order

wp.set_module_options({"enable_backward": False})

CAPACITY = 1024  # nodes of a block's shared window: 7 floats each, 28 KiB of static shared memory (<= 48 KiB)
ORDERS = ("input", "morton", "interleaved")


@wp.func
def scatter_stencil(node: wp.array4d(dtype=wp.vec4), kinematic_node: wp.array4d(dtype=wp.vec4), base: wp.vec3i,
                    w: wp.mat33, value: wp.vec4, kinematic_value: wp.vec4):
    for a in range(3):
        for b in range(3):
            for c in range(3):
                weight = w[a, 0] * w[b, 1] * w[c, 2]
                i, j, k = base[0] + a, base[1] + b, base[2] + c
                add_node(node, 0, i, j, k, weight * value)
                add_node(kinematic_node, 0, i, j, k, weight * kinematic_value)


# Every lane of the block calls it (uniform control flow: it has barriers). Shared layout: component-major
# (acc[c * cap + n]), so lanes on neighbouring nodes hit different banks. The CPU runs a block's lanes as fibers
# (WP_TILE_SYNC is their barrier, __syncthreads on CUDA), one block at a time, so a static array stands for
# shared memory and plain adds for the atomics.
_SHARED_SNIPPET = "    constexpr int cap = " + str(CAPACITY) + ";\n" + """
#if defined(__CUDA_ARCH__)
    __shared__ float acc[7 * cap];
    const int lane = threadIdx.x, lanes = blockDim.x;
#else
    static float acc[7 * cap];
    const int lane = WP_TILE_THREAD_IDX, lanes = WP_TILE_BLOCK_DIM;
#endif
    const int nj = extent[1], nk = extent[2], count = extent[0] * nj * nk;
    for (int n = lane; n < count; n += lanes)
        for (int c = 0; c < 7; ++c)
            acc[c * cap + n] = 0.0f;
    WP_TILE_SYNC();
    if (has) {
        const float val[7] = {value[0], value[1], value[2], value[3], kinematic_value[0], kinematic_value[1],
                              kinematic_value[2]};
        const int o = ((base[0] - lo[0]) * nj + (base[1] - lo[1])) * nk + (base[2] - lo[2]);
        auto add = [&](int n, float weight) {
            for (int e = 0; e < 7; ++e) {
#if defined(__CUDA_ARCH__)
                atomicAdd(&acc[e * cap + n], weight * val[e]);
#else
                acc[e * cap + n] += weight * val[e];
#endif
            }
        };
        if (rotate) {
            // each lane starts its stencil at node lane % 27: lanes on one base add to different nodes at a time
            const int start = lane % 27;
            for (int t = 0; t < 27; ++t) {
                const int s = t + start < 27 ? t + start : t + start - 27, a = s / 9, b = (s / 3) % 3, c = s % 3;
                const float wa = a == 0 ? w.data[0][0] : (a == 1 ? w.data[1][0] : w.data[2][0]);
                const float wb = b == 0 ? w.data[0][1] : (b == 1 ? w.data[1][1] : w.data[2][1]);
                const float wc = c == 0 ? w.data[0][2] : (c == 1 ? w.data[1][2] : w.data[2][2]);
                add(o + (a * nj + b) * nk + c, wa * wb * wc);
            }
        } else {
            for (int a = 0; a < 3; ++a)
                for (int b = 0; b < 3; ++b) {
                    const float wab = w.data[a][0] * w.data[b][1];
                    for (int c = 0; c < 3; ++c)
                        add(o + (a * nj + b) * nk + c, wab * w.data[c][2]);
                }
        }
    }
    WP_TILE_SYNC();
    for (int n = lane; n < count; n += lanes) {
        const float mass = acc[3 * cap + n];
        if (mass != 0.0f) {
            const int i = lo[0] + n / (nj * nk), j = lo[1] + (n / nk) % nj, k = lo[2] + n % nk;
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900)
            atomicAdd(reinterpret_cast<float4*>(&wp::index(node, f, i, j, k)),
                      make_float4(acc[n], acc[cap + n], acc[2 * cap + n], mass));
            atomicAdd(reinterpret_cast<float4*>(&wp::index(kinematic_node, f, i, j, k)),
                      make_float4(acc[4 * cap + n], acc[5 * cap + n], acc[6 * cap + n], 0.0f));
#else
            wp::atomic_add(&wp::index(node, f, i, j, k), wp::vec4(acc[n], acc[cap + n], acc[2 * cap + n], mass));
            wp::atomic_add(&wp::index(kinematic_node, f, i, j, k),
                           wp::vec4(acc[4 * cap + n], acc[5 * cap + n], acc[6 * cap + n], 0.0f));
#endif
        }
    }
    WP_TILE_SYNC();  // before a grid-stride loop's next block zeroes acc
"""


@wp.func_native(_SHARED_SNIPPET)
def scatter_window(node: wp.array4d(dtype=wp.vec4), kinematic_node: wp.array4d(dtype=wp.vec4), f: int, base: wp.vec3i,
                   w: wp.mat33, value: wp.vec4, kinematic_value: wp.vec4, lo: wp.vec3i, extent: wp.vec3i, has: int,
                   rotate: int):
    """The block's particles (``has``: this lane holds one) summed over the window ``lo + [0, extent)`` in shared
    memory, then each node with mass added to ``node`` / ``kinematic_node`` (field ``f``) once. ``rotate``
    (the same for the block): each lane visits its 27 nodes from a different one."""
    ...


@wp.kernel
def scatter_global(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), vk: wp.array(dtype=wp.vec3),
                   m: wp.array(dtype=float), origin: wp.vec3, inv_dx: float, node: wp.array4d(dtype=wp.vec4),
                   kinematic_node: wp.array4d(dtype=wp.vec4)):
    p = wp.tid()
    base, fx, w = stencil(x[p], origin, inv_dx)
    mp = m[p]
    q = mp * v[p]
    qk = mp * vk[p]
    scatter_stencil(node, kinematic_node, base, w, wp.vec4(q[0], q[1], q[2], mp), wp.vec4(qk[0], qk[1], qk[2], 0.0))


@wp.kernel
def scatter_shared(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), vk: wp.array(dtype=wp.vec3),
                   m: wp.array(dtype=float), n: int, origin: wp.vec3, inv_dx: float, node: wp.array4d(dtype=wp.vec4),
                   kinematic_node: wp.array4d(dtype=wp.vec4), window: wp.array(dtype=int), rotate: int):
    """Launched over ``n`` rounded up to whole blocks. A lane past the end takes the last particle's stencil (in
    its block, so the window is unchanged) and adds nothing; ``window[block]`` <- the window's node count."""
    p = wp.tid()
    has = wp.where(p < n, 1, 0)
    pp = wp.min(p, n - 1)
    base, fx, w = stencil(x[pp], origin, inv_dx)
    mp = m[pp]
    q = mp * v[pp]
    qk = mp * vk[pp]
    value = wp.vec4(q[0], q[1], q[2], mp)
    kinematic_value = wp.vec4(qk[0], qk[1], qk[2], 0.0)
    lo = wp.vec3i()
    hi = wp.vec3i()
    for d in range(3):
        lo[d] = wp.tile_extract(wp.tile_min(wp.tile(base[d])), 0)
        hi[d] = wp.tile_extract(wp.tile_max(wp.tile(base[d])), 0)
    extent = hi - lo + wp.vec3i(3, 3, 3)
    count = extent[0] * extent[1] * extent[2]
    if p % wp.block_dim() == 0:
        window[p // wp.block_dim()] = count
    if count <= CAPACITY:  # the same for the whole block
        scatter_window(node, kinematic_node, 0, base, w, value, kinematic_value, lo, extent, has, rotate)
    elif has != 0:
        scatter_stencil(node, kinematic_node, base, w, value, kinematic_value)


def stencil_bases(x: np.ndarray, origin: np.ndarray, inv_dx: np.float32) -> np.ndarray:
    """Each particle's stencil base node (as ``stencil``, float32), flattened to one int64 key."""
    base = np.floor((x - origin) * inv_dx - np.float32(0.5)).astype(np.int64)
    return (base[:, 0] << 42) + (base[:, 1] << 21) + base[:, 2]


def interleave(key: np.ndarray, block: int) -> np.ndarray:
    """Order (of rows already in Morton order) that sorts each chunk of ``block`` rows by (rank of the row among
    the chunk's rows of the same stencil base, row): the chunk's first lanes hold one particle per base."""
    n = len(key)
    row = np.arange(n)
    chunk = row // block
    by_base = np.lexsort((row, key, chunk))
    ck = np.stack([chunk[by_base], key[by_base]], 1)
    start = np.r_[True, np.any(ck[1:] != ck[:-1], axis=1)]
    first = np.maximum.accumulate(np.where(start, np.arange(n), 0))
    rank = np.empty(n, np.int64)
    rank[by_base] = np.arange(n) - first
    return np.lexsort((row, rank, chunk))


def warp_same_base(key: np.ndarray) -> float:
    """Mean over 32-lane warps of the most lanes sharing one stencil base (1: no shared-address conflicts)."""
    warp = np.arange(len(key)) // 32
    pairs, counts = np.unique(np.stack([warp, key], 1), axis=0, return_counts=True)
    most = np.zeros(warp[-1] + 1, np.int64)
    np.maximum.at(most, pairs[:, 0], counts)
    return float(most.mean())


def compare(ref: np.ndarray, got: np.ndarray) -> dict:
    """Largest relative difference per node over the nodes where either grid is non-zero: mass (w of the physics
    grid), momentum (its xyz, as a vector) and kinematic momentum."""
    ref, got = ref[0].reshape(-1, 2, 4), got[0].reshape(-1, 2, 4)
    live = np.any(ref != 0.0, axis=(1, 2)) | np.any(got != 0.0, axis=(1, 2))
    r, g = ref[live].astype(np.float64), got[live].astype(np.float64)

    def rel(a, b):
        return float((np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-30)).max())

    return {"nodes": int(live.sum()), "mass": rel(g[:, 0, 3:], r[:, 0, 3:]), "momentum": rel(g[:, 0, :3], r[:, 0, :3]),
            "kinematic_momentum": rel(g[:, 1, :3], r[:, 1, :3])}


def run_scene(path: str, device, repeat: int, blocks: list[int]) -> dict:
    data = np.load(path, allow_pickle=True)
    grid = json.loads(str(data["meta"]))["grid"]
    origin = np.asarray(grid["origin"], np.float32)
    inv_dx = np.float32(1.0 / grid["dx"])
    x_np = data["particles.positions"].astype(np.float32)
    n = len(x_np)
    assert np.isfinite(x_np).all()
    # a rigid motion on top of the stored (zero) velocities, so that the momentum check compares something
    r = x_np.astype(np.float64) - x_np.mean(0)
    v_np = (data["particles.velocities"] + np.array([0.6, -0.4, 0.3]) + np.cross([0.2, 0.5, -0.3], r)).astype(np.float32)
    turn = np.radians(40.0)
    rz = np.array([[np.cos(turn), -np.sin(turn), 0.0], [np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    vk_np = (0.5 * v_np @ rz.T).astype(np.float32)
    m_np = (data["particles.volumes"] * data["particles.densities"]).astype(np.float32)
    spec = SimpleNamespace(origin=tuple(grid["origin"]), dx=grid["dx"], shape=tuple(grid["shape"]))
    morton = cell_order(x_np, spec, data["particles.body"])
    key_morton = stencil_bases(x_np[morton], origin, inv_dx)

    shape = (1, *grid["shape"])
    node = wp.zeros(shape, dtype=wp.vec4, device=device)
    kinematic_node = wp.zeros(shape, dtype=wp.vec4, device=device)
    out = {"scene": path, "particles": n, "grid": grid["shape"], "capacity": CAPACITY, "runs": []}
    name = os.path.splitext(os.path.basename(path))[0]
    for block in blocks:
        num_blocks = -(-n // block)
        # lanes a block runs with: 1 on the CPU without cooperative lanes (its window: one particle's stencil)
        lanes = block if device.is_cuda or wp.config.enable_cpu_blocks else 1
        window = wp.zeros(num_blocks * block // lanes, dtype=int, device=device)
        for order_name in ORDERS:
            if order_name == "input":
                order = np.arange(n)
            elif order_name == "morton":
                order = morton
            else:
                order = morton[interleave(key_morton, block)]
            x, v, vk, m = (wp.array(a[order], dtype=dt, device=device) for a, dt in
                           ((x_np, wp.vec3), (v_np, wp.vec3), (vk_np, wp.vec3), (m_np, float)))
            args = [x, v, vk, m]
            tail = [wp.vec3(*origin), float(inv_dx), node, kinematic_node]
            kernels = {
                "global": lambda: wp.launch(scatter_global, n, inputs=args + tail, device=device, block_dim=block),
                "shared": lambda: wp.launch(scatter_shared, num_blocks * block, inputs=[*args, n, *tail, window, 0],
                                            device=device, block_dim=block),
                "shared_rot": lambda: wp.launch(scatter_shared, num_blocks * block, inputs=[*args, n, *tail, window, 1],
                                                device=device, block_dim=block),
            }
            diff = {}
            for kernel, launch in kernels.items():  # the sums first, one launch each from zero
                node.zero_()
                kinematic_node.zero_()
                launch()
                sums = np.stack([node.numpy(), kinematic_node.numpy()], -2)
                if kernel == "global":
                    ref = sums
                else:
                    diff[kernel] = compare(ref, sums)
            del ref, sums
            count = window.numpy()[:-(-n // lanes)]
            run = {"order": order_name, "block": block, "lanes": lanes, "blocks": len(count),
                   "shared_fraction": float((count <= CAPACITY).mean()),
                   "window_nodes": {"median": float(np.median(count)), "p90": float(np.percentile(count, 90)),
                                    "max": int(count.max())},
                   "warp_same_base": warp_same_base(stencil_bases(x_np[order], origin, inv_dx)),
                   "relative_difference": diff, "ms_per_launch": {}}
            rounds = 2 if device.is_cuda else 1
            for _ in range(rounds):  # alternated
                for kernel, launch in kernels.items():
                    ms = time_launches(device, launch, repeat if device.is_cuda else 1)
                    run["ms_per_launch"].setdefault(kernel, []).append(round(ms, 4))
            for kernel in kernels:
                ms = " ".join(f"{t:.4f}" for t in run["ms_per_launch"][kernel])
                extra = ""
                if kernel in diff:
                    d = diff[kernel]
                    extra = (f"  max rel diff mass {d['mass']:.1e} momentum {d['momentum']:.1e} kinematic "
                             f"{d['kinematic_momentum']:.1e}")
                if kernel == "shared":
                    extra += (f", shared blocks {100 * run['shared_fraction']:.1f} %, window median "
                              f"{run['window_nodes']['median']:.0f}, warp same base {run['warp_same_base']:.2f}")
                print(f"{name} {order_name:11s} {block:4d} {kernel:10s} {ms} ms/launch{extra}", flush=True)
            out["runs"].append(run)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="+")
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--block", default="128,256", help="threads per block, comma-separated")
    parser.add_argument("--cpu-one-lane", action="store_true",
                        help="on the CPU one lane per block (Warp's default) instead of `block` cooperative lanes")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    wp.init()
    device = wp.get_device(args.device)
    if device.is_cpu:
        wp.config.enable_cpu_blocks = not args.cpu_one_lane
    blocks = [int(b) for b in args.block.split(",")]
    results = [run_scene(path, device, args.repeat, blocks) for path in args.scenes]
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": device.name, "arch": getattr(device, "arch", None), "capacity": CAPACITY,
                       "cpu_one_lane": None if device.is_cuda else args.cpu_one_lane,
                       "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
