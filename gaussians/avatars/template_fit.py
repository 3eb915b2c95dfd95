"""Fit Anny to a trained human splat: a skinned template in the splat's own canonical pose.

A trained 3DGS / Animatable-Gaussians / GauHuman avatar has no skeleton. ``fit_template`` finds
one from the Gaussian centres alone:

1. **Frame** (``gaussians.avatars.splat_frame``): up axis, facing and unit, unless a transform is given;
   clouds no standing human could be are refused (``NotAHumanError``).
2. **Model**: Anny's rest mesh as a differentiable function of six phenotype values (gender, age,
   muscle, weight, height, proportions; Anny's own blendshape coefficients and rest model, reused
   from ``anny`` as they are), posed by our forward kinematics (local rotations about the rest
   heads, world axes, ``gaussians.motion.base``) and Anny's vertex skinning weights, then moved by a
   similarity (rotation, uniform scale, translation) (``gaussians.avatars.anny_body``).
3. **Objective** (robust two-way distance): each subsampled Gaussian centre to the plane of its
   nearest visible mesh vertex (one-sided: a Gaussian *outside* the body, e.g. clothing, hair or a
   floater, costs a bounded Geman-McClure penalty of scale 1.5 cm; one *inside* a wider, stronger
   one, since a body larger than its Gaussians is wrong), the worst 5 % trimmed; each mesh vertex to
   its nearest Gaussian (coverage, the worst 10 % trimmed); priors on the pose change from the
   start, the phenotype (age above all) and the scale. Correspondences are re-found every
   iteration (k-d trees on the CPU, brute force as one matmul on a GPU), gradients flow through torch
   (Adam). On a GPU each stage's iterations after a short warm-up replay as one captured CUDA graph: an
   iteration is ~1,000 tiny kernels and never waits on the host (the phenotype map runs on the device).
4. **Multi-start**: a short fit from each canonical-pose hypothesis (``t``, ``a``, ``star``, ``da``;
   ``gaussians.avatars.canonical_pose``), with the facing turned by 180 deg too when the facing was unclear;
   the best start is refined with the phenotype free. The reported hypothesis is the one nearest
   to the fitted pose (arm elevation and leg abduction).
5. **Quality gate**: too many Gaussians far from the fitted body -> ``FitError`` with the numbers
   and the options to change.

The result is a ``Template`` whose rig is Anny's ``cmu_mb`` rest rig of the fitted shape, with the
canonical pose ``C`` (rest -> where the Gaussians are) and the mesh posed by it, in the avatar's
canonical frame (metres, y up, facing +z, the rest pose's feet on y = 0); plus the PLY -> canonical
transform and a report. ``anny`` and ``torch`` are imported inside the functions.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gaussians.avatars.anny import anny_rig
from gaussians.avatars.anny_body import AnnyBody
from gaussians.avatars.canonical_pose import POSE_HYPOTHESES, classify_pose, hypothesis_rotations
from gaussians.avatars.splat_frame import SplatFrame, check_humanlike, dense_mask, detect_frame
from gaussians.core.types import GaussianCloud, Rig

if TYPE_CHECKING:
    from gaussians.avatars.ply_template import Template

__all__ = ["FitOptions", "TemplateFit", "FitError", "fit_template", "PHENOTYPE_KEYS"]

logger = logging.getLogger(__name__)

#: Phenotype values fitted (Anny names, each in [0, 1]).
PHENOTYPE_KEYS = ("gender", "age", "muscle", "weight", "height", "proportions")

# Joints whose rotation the fit may change, with the prior weight on that change (per rad^2).
_POSE_PRIOR = {
    "LowerBack": 2.0, "Spine": 2.0, "Spine1": 2.0, "Neck": 1.0, "Neck1": 1.0, "Head": 1.0,
    "LeftShoulder": 4.0, "RightShoulder": 4.0, "LeftArm": 0.05, "RightArm": 0.05, "LeftForeArm": 0.1,
    "RightForeArm": 0.1, "LeftHand": 1.0, "RightHand": 1.0, "LeftUpLeg": 0.05, "RightUpLeg": 0.05,
    "LeftLeg": 0.1, "RightLeg": 0.1, "LeftFoot": 0.5, "RightFoot": 0.5,
}
_COARSE_JOINTS = ("LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg")


class FitError(ValueError):
    """The fitted body leaves too many Gaussians far away (the message has the numbers and the remedies)."""


@dataclass
class FitOptions:
    """Options of ``fit_template`` (all of them shape the result and key its cache).

    Attributes:
        pose_hint: ``"auto"`` (try every hypothesis) or one of ``t``, ``a``, ``star``, ``da``.
        up: ``"auto"`` or the PLY axis that points up (``"+y"``, ``"-y"``, ``"+z"``, ...).
        num_points: Gaussian centres used by the objective (opacity-weighted subsample).
        coarse_iterations: Adam steps per start.
        iterations: Adam steps of the refinement.
        min_opacity: Gaussians below this opacity are ignored by the fit.
        far_m: A Gaussian farther than this from the fitted surface counts as far [m].
        max_far_fraction: More far Gaussians than this fraction -> ``FitError``.
        device: torch device, ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        seed: Seed of the subsampling.
    """

    pose_hint: str = "auto"
    up: str = "auto"
    num_points: int = 3000
    coarse_iterations: int = 50
    iterations: int = 400
    min_opacity: float = 0.1
    far_m: float = 0.05
    max_far_fraction: float = 0.25
    device: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        from gaussians.avatars.splat_frame import UP_CHOICES

        if self.pose_hint not in ("auto",) + POSE_HYPOTHESES:
            raise ValueError(f"pose_hint must be one of {['auto', *POSE_HYPOTHESES]}, got {self.pose_hint!r}")
        if self.up not in UP_CHOICES:
            raise ValueError(f"up must be one of {list(UP_CHOICES)}, got {self.up!r}")
        if self.device not in ("auto", "cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise ValueError(f"device must be 'auto', 'cpu' or 'cuda[:N]', got {self.device!r}")
        for name in ("num_points", "coarse_iterations", "iterations"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.max_far_fraction <= 1.0:
            raise ValueError(f"max_far_fraction must be in (0, 1], got {self.max_far_fraction}")


@dataclass
class TemplateFit:
    """What ``fit_template`` returns.

    Attributes:
        template: Rest rig (``cmu_mb``, fitted shape), canonical pose, and the mesh in that pose with
            Anny's vertex weights, all in the avatar's canonical frame.
        transform: 4x4 map (float64) from the PLY's frame into the canonical frame.
        frame: The detected (or given) frame.
        pose: The canonical-pose hypothesis nearest to the fitted pose.
        phenotype: Fitted phenotype values.
        local_rotations: Fitted local joint rotations (J, 3, 3), float64 (``canonical_pose`` = their FK).
        report: JSON-ready numbers (frame, starts, phenotype, residuals, time).
    """

    template: "Template"
    transform: np.ndarray
    frame: SplatFrame
    pose: str
    phenotype: dict
    local_rotations: np.ndarray
    report: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------- model


def _rotvec_to_matrix(torch, w):
    """Rodrigues for (..., 3) rotation vectors (smooth at 0)."""
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = theta2.clamp_min(1e-24).sqrt()
    small = theta2 < 1e-12
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    zero = torch.zeros_like(w[..., 0])
    k = torch.stack([zero, -w[..., 2], w[..., 1], w[..., 2], zero, -w[..., 0], -w[..., 1], w[..., 0], zero], -1)
    k = k.reshape(w.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def _vertex_normals(torch, v, faces_t):
    fn = torch.cross(v[faces_t[:, 1]] - v[faces_t[:, 0]], v[faces_t[:, 2]] - v[faces_t[:, 0]], dim=1)
    n = torch.zeros_like(v).index_add_(0, faces_t[:, 0], fn).index_add_(0, faces_t[:, 1], fn).index_add_(0, faces_t[:, 2], fn)
    return n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)


def _gm(r2, sigma2):
    """Geman-McClure of squared residuals: ``r^2 / (r^2 + sigma^2)``, in [0, 1)."""
    return r2 / (r2 + sigma2)


class _Nearest:
    """Nearest-neighbour indices for the objective, without gradient: k-d trees on the CPU (SciPy),
    exact brute force on a GPU (no host round trip per iteration)."""

    def __init__(self, torch, device, coverage_points: np.ndarray, chunk: int = 2048, brute: bool | None = None):
        self.t, self.device, self.chunk = torch, device, chunk
        self.on_cpu = device.type == "cpu" if brute is None else not brute
        if self.on_cpu:
            from scipy.spatial import cKDTree

            self.tree = cKDTree
            self.coverage_tree = cKDTree(coverage_points)
        else:
            self.coverage = torch.as_tensor(coverage_points, dtype=torch.float64, device=device)

    def _brute(self, queries, refs):
        # |q|^2 + |r|^2 - 2 q.r as one matmul: ~60x faster on an H100 than the pairwise kernel (3000 x 20,000:
        # 1.1 vs 80 ms); in float64 its rounding (1e-15 m^2 at metre scale) moves no argmin the tests see.
        t = self.t
        return t.cat([t.cdist(queries[i:i + self.chunk], refs, compute_mode="use_mm_for_euclid_dist").argmin(1)
                      for i in range(0, len(queries), self.chunk)])

    def to_moving(self, queries, refs):
        """(Q,) index of each query's nearest point among ``refs`` (which move every iteration)."""
        if self.on_cpu:
            _, i = self.tree(refs.cpu().numpy()).query(queries.cpu().numpy())
            return self.t.as_tensor(i, device=self.device)
        return self._brute(queries, refs)

    def to_coverage(self, queries):
        """(Q,) index of each query's nearest coverage point (fixed)."""
        if self.on_cpu:
            _, i = self.coverage_tree.query(queries.cpu().numpy())
            return self.t.as_tensor(i, device=self.device)
        return self._brute(queries, self.coverage)


@dataclass
class _Start:
    pose: str
    yaw_deg: float
    loss: float = float("inf")
    state: dict | None = None


class _Fitter:
    def __init__(self, body: AnnyBody, points: np.ndarray, coverage_points: np.ndarray, rig0: Rig, options: FitOptions,
                 known_unit: bool, cuda_graph: bool = True):
        t = body.torch
        self.t, self.body, self.opt, self.cuda_graph = t, body, options, cuda_graph
        self.graph_steps = 0  # steps replayed from a captured graph (the report's "cuda_graph_steps")
        self.points = t.tensor(points, dtype=body.dtype, device=body.device)
        self.cov_points = t.tensor(coverage_points, dtype=body.dtype, device=body.device)
        self.nearest = _Nearest(t, body.device, coverage_points)
        self.faces_t = t.tensor(body.faces, dtype=t.long, device=body.device)
        rng = np.random.default_rng(options.seed)
        # Vertices the objective sees: visible ones, at most 6000 (about 1.5 cm apart on Anny); the
        # coverage term uses 3000 of them. Only these are posed per iteration.
        vis = body.visible
        self.rows = np.sort(rng.choice(vis, size=min(6000, len(vis)), replace=False))
        self.rows_t = t.as_tensor(self.rows, device=body.device)
        self.cov_rows = t.as_tensor(np.sort(rng.choice(len(self.rows), size=min(3000, len(self.rows)), replace=False)),
                                    device=body.device)
        self.rig0 = rig0
        # A known unit fixes the size: height then comes from the phenotype, not from a scale.
        self.scale_prior = 100.0 if known_unit else 0.1
        self.names = body.names
        self.prior_w = t.tensor([_POSE_PRIOR.get(n, 0.0) for n in self.names], dtype=body.dtype, device=body.device)
        self.free = t.tensor([n in _POSE_PRIOR for n in self.names], device=body.device)
        self.coarse_free = t.tensor([n in _COARSE_JOINTS for n in self.names], device=body.device)
        with t.no_grad():
            ph = body.phenotype_tensor({})
            self.default_rest = body.rest(ph)
            # rest normals (default shape; the phenotype barely turns them), rotated with each vertex
            self.rest_normals = _vertex_normals(t, self.default_rest[0], self.faces_t)[self.rows_t]
            self.default_rows = body.rest_rows(ph, self.rows_t)

    def params(self, start: _Start):
        t, body = self.t, self.body
        hyp = hypothesis_rotations(self.rig0, start.pose)
        yaw = np.radians(start.yaw_deg)
        return dict(
            hyp=t.tensor(hyp, dtype=body.dtype, device=body.device),
            omega=t.zeros((len(self.names), 3), dtype=body.dtype, device=body.device, requires_grad=True),
            phen=t.zeros(len(PHENOTYPE_KEYS), dtype=body.dtype, device=body.device, requires_grad=True),
            rot=t.tensor([0.0, yaw, 0.0], dtype=body.dtype, device=body.device, requires_grad=True),
            trans=t.zeros(3, dtype=body.dtype, device=body.device, requires_grad=True),
            log_scale=t.zeros(1, dtype=body.dtype, device=body.device, requires_grad=True),
        )

    def phenotype(self, p):
        return {k: self.t.sigmoid(p["phen"][i]) for i, k in enumerate(PHENOTYPE_KEYS)}

    def forward(self, p, free_phenotype: bool):
        t, body = self.t, self.body
        if free_phenotype:
            v, h = body.rest_rows(body.phenotype_tensor(self.phenotype(p)), self.rows_t)
        else:
            v, h = self.default_rows
        local = _rotvec_to_matrix(t, p["omega"]) @ p["hyp"]
        s = body.skinning(h, local)
        posed, normals = body.posed(v, s, self.rows_t, self.rest_normals)
        g = _rotvec_to_matrix(t, p["rot"])
        scale = t.exp(p["log_scale"])
        return scale * (posed @ g.T) + p["trans"], normals @ g.T

    def loss(self, p, free_phenotype: bool, trim: bool = True):
        t = self.t
        vis, normals = self.forward(p, free_phenotype)
        nn_t = self.nearest.to_moving(self.points, vis.detach())
        e = self.points - vis[nn_t]
        n = normals[nn_t].detach()
        n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)
        sd = (e * n).sum(1)
        tangential2 = (e * e).sum(1) - sd * sd
        outside = sd > 0
        d2s = t.where(outside, _gm(sd * sd, 0.015 ** 2), 2.0 * _gm(sd * sd, 0.03 ** 2)) + 0.2 * _gm(tangential2, 0.02 ** 2)
        if trim:
            keep = int(0.95 * len(d2s))
            d2s = t.topk(d2s, keep, largest=False).values
        cv = vis[self.cov_rows]
        e2 = ((self.cov_points[self.nearest.to_coverage(cv.detach())] - cv) ** 2).sum(1)
        s2d = _gm(e2, 0.02 ** 2)
        if trim:
            s2d = t.topk(s2d, int(0.9 * len(s2d)), largest=False).values
        data = d2s.mean() + 0.5 * s2d.mean()
        prior = (self.prior_w * (p["omega"] ** 2).sum(1)).sum() * 1e-2
        phen = self.t.sigmoid(p["phen"])
        prior = prior + 1e-3 * ((phen - 0.5) ** 2).sum() + 2e-2 * (phen[1] - 0.5) ** 2 + self.scale_prior * (p["log_scale"] ** 2).sum()
        return data + prior, data

    def run(self, p, iterations: int, free_phenotype: bool, coarse: bool):
        """``iterations`` Adam steps on ``p`` (in place); the last step's data term. On a GPU the steps after a
        short warm-up replay as one captured CUDA graph (``cuda_graph``): an iteration is ~1,000 small kernels,
        whose launches from Python would cost more than they compute."""
        t = self.t
        graph = self.cuda_graph and p["omega"].is_cuda
        # Fresh leaves: an earlier stage's autograd nodes (made on another stream) must not reach this stage's
        # capture, where the stream mismatch would synchronise and fail it.
        for k in ("omega", "rot", "trans", "log_scale", "phen"):
            p[k] = p[k].detach().clone().requires_grad_(True)
        rate0 = [0.03, 0.01, 0.01, 0.005] + ([0.05] if free_phenotype else [])
        keys = ["omega", "rot", "trans", "log_scale"] + (["phen"] if free_phenotype else [])
        # A captured step reads its rates from device tensors, refilled before each replay.
        lr = [t.tensor(r, dtype=p["omega"].dtype, device=p["omega"].device) if graph else r for r in rate0]
        optim = t.optim.Adam([{"params": [p[k]], "lr": r} for k, r in zip(keys, lr)], capturable=graph)
        mask = (self.coarse_free if coarse else self.free)[:, None].to(p["omega"].dtype)

        def set_rates(k):
            # cosine decay to a fifth of each rate: large steps find the basin, small ones settle in it
            f = 0.2 + 0.4 * (1.0 + np.cos(np.pi * k / iterations))
            for group, r in zip(optim.param_groups, rate0):
                if graph:
                    group["lr"].fill_(r * f)
                else:
                    group["lr"] = r * f

        def step():
            total, data = self.loss(p, free_phenotype)
            total.backward()
            p["omega"].grad *= mask
            optim.step()
            return data.detach()  # no autograd graph outlives its step (nor reaches a capture)

        data, k = None, 0
        if graph:
            warmup = min(3, iterations)
            side = t.cuda.Stream()
            side.wait_stream(t.cuda.current_stream())
            with t.cuda.stream(side):  # warm-up off the capture stream (the recipe of torch.cuda.graphs)
                for k in range(warmup):
                    set_rates(k)
                    optim.zero_grad(set_to_none=True)
                    data = step()
            t.cuda.current_stream().wait_stream(side)
            k = warmup
            if k < iterations:
                try:
                    captured = t.cuda.CUDAGraph()
                    optim.zero_grad(set_to_none=True)  # the captured backward then writes, not adds, the grads
                    with t.cuda.graph(captured):
                        static_data = step()
                except RuntimeError as e:  # an op the capture refuses: the same steps, launched one by one
                    logger.warning("fit: CUDA graph capture failed (%s); stepping eagerly", str(e).splitlines()[0][:200])
                    graph = False
                else:
                    for k in range(k, iterations):
                        set_rates(k)
                        captured.replay()
                    self.graph_steps += iterations - warmup
                    data, k = static_data, iterations
        for k in range(k, iterations):
            set_rates(k)
            optim.zero_grad()
            data = step()
        return float(data) if data is not None else float("inf")


# ---------------------------------------------------------------------------------------- fit


def _opacity_sample(means: np.ndarray, opacities: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if len(means) <= n:
        return np.arange(len(means))
    p = opacities / opacities.sum()
    return np.sort(rng.choice(len(means), size=n, replace=False, p=p))


def _torch_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def fit_template(
    cloud: GaussianCloud,
    options: FitOptions | None = None,
    transform: np.ndarray | None = None,
    where: str = "splat",
    progress: bool = False,
    body_file: str | None = None,
    cuda_graph: bool = True,
):
    """Fit Anny (shape, canonical pose, similarity) to a human splat (module docstring).

    Args:
        cloud: The trained Gaussians in the PLY's frame.
        options: Fit options (``FitOptions()`` when None).
        transform: Optional 4x4 map PLY -> world (``avatar.ply_transform``); skips frame detection.
        where: Name of the input for messages (the file).
        progress: Show a progress bar (tqdm).
        body_file: Anny's body exported by ``gaussians.avatars.anny_body.export_fit_body`` instead of the
            installed ``anny`` package (the same result; for machines without ``anny``).
        cuda_graph: On a CUDA device, replay each stage's iterations as one CUDA graph (the same steps;
            False launches them one by one, for comparison).

    Returns:
        ``TemplateFit``.

    Raises:
        NotAHumanError: for clouds no standing human could be (before fitting).
        FitError: when more than ``max_far_fraction`` of the Gaussians stay over ``far_m`` from the fit.
    """
    import torch

    from gaussians.avatars.ply_template import Template, transfer_weights, transform_cloud
    from gaussians.core.skinning import topk_weights

    opt = options or FitOptions()
    t0 = time.perf_counter()
    op = cloud.opacities.astype(np.float64)
    if transform is None:
        frame = detect_frame(cloud.means, op, up=opt.up, min_opacity=opt.min_opacity, where=where)
    else:
        tr = np.asarray(transform, np.float64)
        a = tr[:3, :3]
        s = float(np.cbrt(np.linalg.det(a)))
        frame = SplatFrame(a / s, s, tr[:3, 3].copy(), "given", "given", "given", float("nan"), float("inf"), float("inf"))
    shape = check_humanlike(cloud.means, op, frame, min_opacity=opt.min_opacity, where=where)
    world = transform_cloud(cloud, frame.transform)
    keep = np.flatnonzero((op >= opt.min_opacity) & np.all(np.isfinite(world.means), axis=1))
    keep = keep[dense_mask(world.means[keep])]  # isolated floaters take no part in the fit
    x_all = world.means[keep].astype(np.float64)
    sample = keep[_opacity_sample(x_all, op[keep], opt.num_points, opt.seed)]
    cover = keep[_opacity_sample(x_all, op[keep], max(20000, opt.num_points), opt.seed + 1)]
    points = world.means[sample].astype(np.float64)

    device = _torch_device(opt.device)
    torch.manual_seed(opt.seed)
    body = AnnyBody(device, source=body_file)
    with torch.no_grad():
        v0, h0, tails0, poses0 = body.rest(body.phenotype_tensor({}))
    rig0 = anny_rig(body.names, body.parents, poses0.cpu().numpy(), h0.cpu().numpy(), _tails(tails0, h0))
    fitter = _Fitter(body, points, world.means[cover].astype(np.float64), rig0, opt, frame.unit in ("m", "cm", "mm"),
                     cuda_graph=cuda_graph)

    poses = POSE_HYPOTHESES if opt.pose_hint == "auto" else (opt.pose_hint,)
    yaws = (0.0,) if frame.facing_confidence > 0.02 else (0.0, 180.0)
    starts = [_Start(pz, yw) for pz in poses for yw in yaws]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(starts) + 1, desc="fit template", unit="stage")
    for st in starts:
        p = fitter.params(st)
        st.loss = fitter.run(p, opt.coarse_iterations, free_phenotype=False, coarse=True)
        st.state = p
        logger.info("fit start %s (yaw %+.0f deg): data term %.4f", st.pose, st.yaw_deg, st.loss)
        if bar:
            bar.update(1)
    best = min(starts, key=lambda s_: s_.loss)
    p = best.state
    t_starts = time.perf_counter() - t0
    final = fitter.run(p, opt.iterations, free_phenotype=True, coarse=False)
    t_refine = time.perf_counter() - t0 - t_starts
    if bar:
        bar.update(1)
        bar.close()

    with torch.no_grad():
        phen = {k: float(v) for k, v in fitter.phenotype(p).items()}
        v_rest, h_rest, tails_rest, poses_rest = body.rest(body.phenotype_tensor(fitter.phenotype(p)))
        local = (_rotvec_to_matrix(torch, p["omega"]) @ p["hyp"]).cpu().numpy().astype(np.float64)
        g = _rotvec_to_matrix(torch, p["rot"]).cpu().numpy().astype(np.float64)
        scale = float(torch.exp(p["log_scale"]).cpu())
        trans = p["trans"].detach().cpu().numpy().astype(np.float64)
    # Canonical frame: the fitted similarity's rotation and translation moved onto the Gaussians, its
    # scale kept in the body, so the rest pose stands on y = 0 facing +z.
    undo = np.eye(4)
    undo[:3, :3] = g.T
    undo[:3, 3] = -g.T @ trans
    ply_to_canonical = undo @ frame.transform
    rig = anny_rig(body.names, body.parents, poses_rest.cpu().numpy(), scale * h_rest.cpu().numpy(),
                   scale * _tails(tails_rest, h_rest))
    from gaussians.core.skinning import lbs_numpy
    from gaussians.motion.base import forward_kinematics

    canonical_pose = forward_kinematics(rig, local).astype(np.float32)
    dense = body.weights.cpu().numpy()  # (V, J) float64, J = len(rig): the rig is Anny's skeleton
    vidx, vw = topk_weights(dense, body.vidx.shape[1])  # all of Anny's influences; Gaussians keep their top 4
    verts = lbs_numpy((scale * v_rest.cpu().numpy()).astype(np.float32), vidx, vw, canonical_pose)
    template = Template(rig, verts.astype(np.float32), body.faces.astype(np.int32), vidx, vw,
                        canonical_pose=canonical_pose)
    pose_name, pose_angles = classify_pose(rig, local)

    # Residuals of every Gaussian against the fitted surface, per body part.
    canon = transform_cloud(cloud, ply_to_canonical)
    gidx, gw, dist = transfer_weights(canon.means, template, 4)
    from gaussians.avatars.regions import REGION_NAMES, label_regions

    region = label_regions(gidx, gw, rig.joint_names)
    opaque = op >= opt.min_opacity
    far = opaque & (dist > opt.far_m)
    far_fraction = float(far.sum() / max(1, opaque.sum()))
    per_part = {}
    for r in np.unique(region[opaque]):
        d = dist[opaque & (region == r)]
        per_part[REGION_NAMES[r]] = {"count": int(len(d)), "mean_m": float(d.mean()), "p90_m": float(np.percentile(d, 90)),
                                     "p99_m": float(np.percentile(d, 99))}
    from scipy.spatial import cKDTree

    vis = verts[body.visible]
    gd, _ = cKDTree(canon.means[opaque].astype(np.float64)).query(vis.astype(np.float64), workers=-1)
    seconds = time.perf_counter() - t0
    report = {
        "input": where,
        "gaussians": len(cloud),
        "frame": frame.report(),
        "proportions": shape,
        "starts": [{"pose": s_.pose, "yaw_deg": s_.yaw_deg, "data_term": s_.loss} for s_ in starts],
        "start_chosen": {"pose": best.pose, "yaw_deg": best.yaw_deg},
        "pose_hypothesis": pose_name,
        "pose_angles": pose_angles,
        "phenotype": phen,
        "scale": scale,
        "final_data_term": final,
        "gaussian_to_surface": {
            "mean_m": float(dist[opaque].mean()), "p90_m": float(np.percentile(dist[opaque], 90)),
            "p99_m": float(np.percentile(dist[opaque], 99)), "far_m": opt.far_m, "far_fraction": far_fraction,
            "per_part": per_part},
        "surface_to_gaussian": {"mean_m": float(gd.mean()), "coverage_1cm": float(np.mean(gd <= 0.01)),
                                "coverage_2cm": float(np.mean(gd <= 0.02))},
        "device": device,
        "cuda_graph_steps": fitter.graph_steps,
        "body": body.source,
        "seconds": seconds,
        "seconds_to_starts_end": t_starts,
        "seconds_refine": t_refine,
    }
    logger.info("%s: fitted Anny in %.1f s: pose %s (start %s, yaw %+.0f), scale %.3f, Gaussian->surface mean %.1f mm, "
                "p90 %.1f mm, %.1f %% over %.0f cm, coverage(2 cm) %.1f %%", where, seconds, pose_name, best.pose,
                best.yaw_deg, scale, 1e3 * report["gaussian_to_surface"]["mean_m"], 1e3 * report["gaussian_to_surface"]["p90_m"],
                100 * far_fraction, 100 * opt.far_m, 100 * report["surface_to_gaussian"]["coverage_2cm"])
    if far_fraction > opt.max_far_fraction:
        raise FitError(
            f"{where}: the fitted body leaves {100 * far_fraction:.0f} % of the Gaussians over {100 * opt.far_m:.0f} cm away "
            f"(allowed {100 * opt.max_far_fraction:.0f} %; Gaussian->surface mean {1e3 * report['gaussian_to_surface']['mean_m']:.0f} mm, "
            f"p90 {1e3 * report['gaussian_to_surface']['p90_m']:.0f} mm; detected up {frame.up}, unit {frame.unit}, pose "
            f"{pose_name}). Try --pose-hint t|a|star|da, --up +y|-y|+z|..., the frame (avatar.ply_transform) or a skinned "
            "template (avatar.template).")
    if far_fraction > 0.5 * opt.max_far_fraction:
        logger.warning("%s: %.0f %% of the Gaussians are over %.0f cm from the fitted body (loose clothing, hair or floaters?)",
                       where, 100 * far_fraction, 100 * opt.far_m)
    return TemplateFit(template, ply_to_canonical, frame, pose_name, phen, local, report)


def _tails(tails, heads) -> np.ndarray:
    """Anny's rest bone tails (our world, (J, 3)) as NumPy; the heads where the rig has none."""
    return (tails if tails is not None else heads).cpu().numpy()
