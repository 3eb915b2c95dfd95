"""Accuracy and speed of the automatic template fit on synthetic splats with known truth.

    python bench/fit_accuracy.py [--gaussians 6000] [--device cpu|cuda] [--cases t:z_up_cm,a:y_down_m,...]
    python bench/fit_accuracy.py --save-cases DIR ...          # write the cases (.npz) and stop (needs anny)
    python bench/fit_accuracy.py --load-cases DIR --body anny_fit_body.pt --device cuda   # no anny needed

Each case: Anny's Gaussians with a random adult phenotype in a canonical pose, a skirt layer,
10 % floaters, moved to a file frame and unit (``gaussians.avatars.synthetic_human``); prints a markdown
row per case (pose found, body Gaussian -> surface mean, joint error, weights within L1 0.1, fit time).
``--body`` is Anny's body exported by ``python -m gaussians.avatars.anny_body FILE`` (the same fit, for a
machine without ``anny``). ``--repeat-first`` fits the first case once more before the table (warm-up:
CUDA context, kernels), so every row is a warm time.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from gaussians import FitOptions, fit_template
from gaussians.avatars.synthetic_human import SyntheticSplat, fit_errors, random_phenotype
from gaussians.core.types import GaussianCloud

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--gaussians", type=int, default=6000)
p.add_argument("--device", default="cpu")
p.add_argument("--cases", default="t:z_up_cm,a:y_down_m,star:z_up_mm,da:y_up_m")
p.add_argument("--save-cases", type=Path, default=None)
p.add_argument("--load-cases", type=Path, default=None)
p.add_argument("--body", default=None)
p.add_argument("--repeat-first", action="store_true")
p.add_argument("--no-cuda-graph", action="store_true", help="launch the fit's steps one by one on CUDA (A/B)")
args = p.parse_args()

CLOUD = [f.name for f in dataclasses.fields(GaussianCloud)]


def case_file(folder: Path, case: str) -> Path:
    return folder / f"fitcase_{case.replace(':', '_')}_{args.gaussians}.npz"


def make_case(seed: int, case: str) -> SyntheticSplat:
    pose, frame = case.split(":")
    if args.load_cases:
        z = np.load(case_file(args.load_cases, case), allow_pickle=False)
        cloud = GaussianCloud(**{k: z["cloud_" + k] for k in CLOUD})
        rest = {f.name: (z[f.name] if f.name not in ("pose", "joint_names") else z[f.name].tolist())
                for f in dataclasses.fields(SyntheticSplat) if f.name != "cloud"}
        return SyntheticSplat(cloud=cloud, **rest)
    from gaussians.avatars.synthetic_human import synthetic_splat

    syn = synthetic_splat(pose=pose, frame=frame, phenotype=random_phenotype(seed), num_gaussians=args.gaussians, seed=seed,
                          yaw_deg=float(np.random.default_rng(seed).uniform(-8, 8)))
    if args.save_cases:
        args.save_cases.mkdir(parents=True, exist_ok=True)
        arrays = {"cloud_" + k: getattr(syn.cloud, k) for k in CLOUD}
        arrays.update({f.name: np.asarray(getattr(syn, f.name)) for f in dataclasses.fields(SyntheticSplat) if f.name != "cloud"})
        np.savez_compressed(case_file(args.save_cases, case), **arrays)
    return syn


cases = args.cases.split(",")
syns = [make_case(seed, case) for seed, case in enumerate(cases, start=1)]
if args.save_cases:
    print(f"saved {len(syns)} cases to {args.save_cases}")
    raise SystemExit(0)
if args.repeat_first:
    t = time.perf_counter()
    fit_template(syns[0].cloud, FitOptions(device=args.device, seed=1), body_file=args.body, cuda_graph=not args.no_cuda_graph)
    print(f"warm-up fit: {time.perf_counter() - t:.1f} s", flush=True)
print("| case | Gaussians (all) | pose found | body Gaussian->surface mean | joints mean / max | weights within L1 0.1 | fit s |")
print("|---|---|---|---|---|---|---|")
for seed, (case, syn) in enumerate(zip(cases, syns), start=1):
    pose, frame = case.split(":")
    t = time.perf_counter()
    fit = fit_template(syn.cloud, FitOptions(device=args.device, seed=seed), body_file=args.body, cuda_graph=not args.no_cuda_graph)
    seconds = time.perf_counter() - t
    e = fit_errors(syn, fit)
    print(f"| {pose}, {frame} | {len(syn.cloud)} | {fit.pose} | {1e3 * e['surface_mean_m']:.2f} mm | "
          f"{1e3 * e['joint_mean_m']:.1f} / {1e3 * e['joint_max_m']:.1f} mm | {e['weights_within_0.1']:.3f} | {seconds:.1f} |"
          f" starts {fit.report['seconds_to_starts_end']:.1f} s, refine {fit.report['seconds_refine']:.1f} s,"
          f" graph steps {fit.report['cuda_graph_steps']}",
          flush=True)
