"""Which op of a fit step synchronises with the host (that breaks its CUDA graph capture): one coarse and one
refinement step under torch.cuda.set_sync_debug_mode("error"), then the fit itself (torch only; no Warp).

    python3 bench/gpu/diag_fit_sync.py CASE.npz BODY.pt
"""

import dataclasses
import sys
import traceback

import numpy as np
import torch

from gaussians.avatars import template_fit as tf
from gaussians.core.types import GaussianCloud

z = np.load(sys.argv[1])
cloud = GaussianCloud(**{f.name: z["cloud_" + f.name] for f in dataclasses.fields(GaussianCloud)})
run = tf._Fitter.run
checked = set()


def checked_run(self, p, iterations, free_phenotype, coarse):
    if free_phenotype not in checked:
        checked.add(free_phenotype)
        q = {k: (v.detach().clone().requires_grad_(v.requires_grad)) for k, v in p.items()}
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            total, _ = self.loss(q, free_phenotype)
            total.backward()
            print(f"stage free_phenotype={free_phenotype}: no host synchronisation in a step", flush=True)
        except RuntimeError:
            print(f"stage free_phenotype={free_phenotype}: a step synchronises:", flush=True)
            traceback.print_exc(limit=12)
        finally:
            torch.cuda.set_sync_debug_mode(0)
    return run(self, p, iterations, free_phenotype, coarse)


tf._Fitter.run = checked_run
fit = tf.fit_template(cloud, tf.FitOptions(device="cuda", seed=1), body_file=sys.argv[2], where=sys.argv[1])
r = fit.report
print(f"fit {r['seconds']:.1f} s (starts {r['seconds_to_starts_end']:.1f} s, refine {r['seconds_refine']:.1f} s), graph steps "
      f"{r['cuda_graph_steps']}, pose {fit.pose}, mean {1e3 * r['gaussian_to_surface']['mean_m']:.2f} mm")
