"""Accuracy and speed of the automatic template fit on synthetic splats with known truth.

    python bench/fit_accuracy.py [--gaussians 6000] [--device cpu|cuda] [--cases t:z_up_cm,a:y_down_m,...]

Each case: Anny's Gaussians with a random adult phenotype in a canonical pose, a skirt layer,
10 % floaters, moved to a file frame and unit (``gaussians.avatars.synthetic_human``); prints a markdown
row per case (pose found, body Gaussian -> surface mean, joint error, weights within L1 0.1, fit time).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gaussians import FitOptions, fit_template
from gaussians.avatars.synthetic_human import fit_errors, random_phenotype, synthetic_splat

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--gaussians", type=int, default=6000)
p.add_argument("--device", default="cpu")
p.add_argument("--cases", default="t:z_up_cm,a:y_down_m,star:z_up_mm,da:y_up_m")
args = p.parse_args()
print("| case | Gaussians (all) | pose found | body Gaussian->surface mean | joints mean / max | weights within L1 0.1 | fit s |")
print("|---|---|---|---|---|---|---|")
for seed, case in enumerate(args.cases.split(","), start=1):
    pose, frame = case.split(":")
    syn = synthetic_splat(pose=pose, frame=frame, phenotype=random_phenotype(seed), num_gaussians=args.gaussians, seed=seed,
                          yaw_deg=float(np.random.default_rng(seed).uniform(-8, 8)))
    t = time.perf_counter()
    fit = fit_template(syn.cloud, FitOptions(device=args.device, seed=seed))
    seconds = time.perf_counter() - t
    e = fit_errors(syn, fit)
    print(f"| {pose}, {frame} | {len(syn.cloud)} | {fit.pose} | {1e3 * e['surface_mean_m']:.2f} mm | "
          f"{1e3 * e['joint_mean_m']:.1f} / {1e3 * e['joint_max_m']:.1f} mm | {e['weights_within_0.1']:.3f} | {seconds:.1f} |",
          flush=True)
