"""The run configuration: one dataclass per YAML section, validated strictly on load.

World frame everywhere: metres, seconds, y up, ground plane at y = 0.

Loading rejects unknown keys and wrong types and reports every error at once, naming the dotted
key (``sim.dx_m``, ``objects[0].mass_kg``). ``--set key.path=value`` overrides use the same paths
(list items as ``objects.0.mass_kg``); values are parsed as YAML.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

import yaml

from sim.materials import MATERIALS
from sim.solver import servo_conflict

__all__ = [
    "AvatarConfig", "AvatarEntryConfig", "MotionConfig", "ObjectConfig", "SimConfig", "MaterialConfig", "CameraConfig",
    "RenderConfig", "EvalConfig", "Config", "ConfigError", "load_config", "config_from_dict", "config_to_dict",
    "apply_overrides",
]


class ConfigError(ValueError):
    """Invalid configuration; the message lists every offending key."""


Vec3 = tuple[float, float, float]
#: Three coordinates, each a number or None ("not set on this axis").
OptionalVec3 = tuple[Optional[float], Optional[float], Optional[float]]


def _option(default, *, solver: str | None = None, convert=None, scene: bool = False, gt=None, ge=None, lt=None,
            le=None, note: str = "", noun: str = "", relative_path: bool = False, servo: bool = False):
    """A config field whose metadata says what it is beyond its type: its range (``gt``, ``ge``, ``lt``,
    ``le``; None values are not checked; ``noun`` goes before the bound and ``note`` after it in the
    message: "must be an integer >= 1"), ``solver`` = the
    ``sim.SolverOptions`` field it sets (through ``convert``, e.g. ``"auto"`` -> None), ``scene`` = it
    shapes the prepared scene (part of the scene cache key), ``relative_path`` = a relative path is taken
    from the config file's folder, ``servo`` = an avatar's override of the ``sim`` key of its name
    (``SolverOptions.rig_servo``; not part of the scene cache key). Validation, the config reference,
    ``solver_options`` and ``cache.SCENE_KEYS`` are derived from these."""
    meta = {"scene": scene, "relative_path": relative_path, "servo": servo}
    bounds = {k: v for k, v in (("gt", gt), ("ge", ge), ("lt", lt), ("le", le)) if v is not None}
    if bounds:
        meta["range"] = bounds
        meta["note"] = note
        meta["noun"] = noun
    if solver is not None:
        meta["solver"] = solver
        meta["convert"] = convert
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def range_text(bounds: dict) -> str:
    """``"> 0"``, ``">= 1"``, ``"in [0, 0.5)"``, ... for a field's ``range`` metadata."""
    lo = [(k, v) for k, v in bounds.items() if k in ("gt", "ge")]
    hi = [(k, v) for k, v in bounds.items() if k in ("lt", "le")]
    if lo and hi:
        (lk, lv), (hk, hv) = lo[0], hi[0]
        return f"in {'(' if lk == 'gt' else '['}{lv:g}, {hv:g}{')' if hk == 'lt' else ']'}"
    k, v = (lo or hi)[0]
    return f"{dict(gt='>', ge='>=', lt='<', le='<=')[k]} {v:g}"


def _in_range(value, bounds: dict) -> bool:
    return all({"gt": value > b, "ge": value >= b, "lt": value < b, "le": value <= b}[k] for k, b in bounds.items())


def _check_ranges(obj, prefix: str, errors: list[str]) -> None:
    """Every ``range`` of ``obj``'s fields, recursively through sections and lists of sections."""
    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            _check_ranges(value, key + ".", errors)
        elif isinstance(value, list) and value and dataclasses.is_dataclass(value[0]):
            for i, item in enumerate(value):
                _check_ranges(item, f"{key}[{i}].", errors)
        elif "range" in f.metadata and isinstance(value, (int, float)) and not isinstance(value, bool):
            bounds = f.metadata["range"]
            if not _in_range(value, bounds):
                text = range_text(bounds)
                verb = "lie" if text.startswith("in ") else "be"
                noun = f"{f.metadata['noun']} " if f.metadata["noun"] else ""
                errors.append(f"{key}: must {verb} {noun}{text}{f.metadata['note']}, got {value}")


#: Constitutive model names (``sim.materials.MATERIALS``).
MaterialModel = Literal[tuple(MATERIALS)]


@dataclass
class AvatarConfig:
    type: Literal["anny", "ply", "smplx"] = "anny"
    """Avatar source: ``anny`` (the Anny body model), ``ply`` (a trained 3DGS PLY at ``path`` skinned
    from the ``template`` mesh, ``gaussians.build_ply_avatar``) or ``smplx`` (an SMPL-X / SMPL-H / SMPL body model
    from your own licensed files at ``model_path``, ``gaussians.build_smplx_avatar``)."""
    path: Optional[str] = _option(None, relative_path=True)
    """``anny``: folder of a saved avatar (gaussians.ply + rig.npz) to load instead of building one;
    ``ply``: the Gaussian PLY file. A relative path is taken from the config's folder."""
    template: Optional[str] = _option(None, relative_path=True)
    """``ply``: the skinned template (a template ``.npz`` or a saved avatar folder with mesh.npz, see
    ``gaussians.avatars.ply_template``) whose nearest surface point gives each Gaussian its weights and rig;
    None or ``auto`` = fit Anny to the Gaussians (frame, unit, shape and canonical pose;
    ``gaussians.avatars.template_fit``), cached in the scene cache folder."""
    ply_transform: Optional[list[list[float]]] = None
    """``ply``: 4x4 matrix (rows) from the PLY's frame into the template's canonical frame (rotation,
    uniform scale, translation); None = already aligned (with a given template) or detected (auto fit)."""
    fit_pose_hint: Literal["auto", "t", "a", "star", "da"] = "auto"
    """``ply`` with the automatic template: the canonical pose to fit from (``auto`` tries all four)."""
    fit_up: Literal["auto", "+y", "-y", "+z", "-z", "+x", "-x"] = "auto"
    """``ply`` with the automatic template: the PLY axis that points up (``auto`` = detected)."""
    fit_device: Literal["auto", "cpu", "cuda"] = "auto"
    """``ply`` with the automatic template: torch device of the fit (``auto`` = CUDA when available)."""
    fill: Literal["auto", "mesh", "gaussians"] = "auto"
    """Interior filling: from the body ``mesh`` (inside test), from the ``gaussians`` alone (density grid,
    flood fill, ray parity), or ``auto`` (the mesh for body models, the Gaussians for ``ply`` avatars,
    whose garments and hair leave the template)."""
    fill_min_opacity: float = _option(0.05, ge=0, lt=1)
    """Gaussians below this opacity do not form the shell when filling from the Gaussians."""
    render_interior: bool = False
    """Render the interior filling too (each filled particle takes the colour and opacity of its
    nearest surface Gaussian and an isotropic extent of half the fill spacing)."""
    rig: Literal["cmu_mb", "default"] = "cmu_mb"
    """Anny rig: ``cmu_mb`` (31 CMU-named bones) or ``default`` (104 bones)."""
    model_path: Optional[str] = _option(None, relative_path=True)
    """``smplx``: the body model file (``SMPLX_NEUTRAL.npz``; ``.pkl`` needs the ``smplx`` extra) or a folder
    holding ``SMPLX_<GENDER>.npz``; a relative path is taken from the config's folder."""
    gender: Literal["neutral", "male", "female"] = "neutral"
    """``smplx``: which model file of the folder is used."""
    betas: list[float] = field(default_factory=list)
    """``smplx``: shape coefficients (the first ``len(betas)`` shape directions); empty = the mean shape."""
    num_gaussians: int = _option(15000, gt=0)
    """Surface Gaussians sampled over the body mesh."""
    position_m: Vec3 = (0.0, 0.0, 0.0)
    """Where the avatar's canonical origin (between the feet, on the ground) is placed [m]."""
    yaw_deg: float = 0.0
    """Rotation about +y applied to the avatar and its motion [deg]; 0 faces +z."""
    phenotype: dict = field(default_factory=dict)
    """Anny phenotype parameters (e.g. ``{gender: 0.5, weight: 0.7}``), values in [0, 1]."""
    seed: int = 0
    """Random seed of the Gaussian sampling."""
    bone_spacing_m: Optional[float] = _option(None, gt=0)
    """Lattice step of the bone particles [m]; None = the interior fill spacing."""
    bone_radius_cap_m: float = _option(0.03, gt=0)
    """Largest radius of a bone's particle capsule [m] (also bounded by half the distance to the skin)."""
    bone_meshes: Optional[str] = _option(None, relative_path=True)
    """OSSO-style bone meshes: a folder of ``<joint_name>.glb|.obj|.ply|.stl`` files or one ``.glb`` scene
    with nodes named after joints, in metres in the canonical frame (``gaussians.read_bone_meshes``); a
    relative path is taken from the config's folder. Covered bones get particles inside their mesh, the
    others capsules. None = capsules for every bone."""
    bone_downsample: int = _option(1, ge=1, noun='an integer')
    """Voxel-grid downsampling factor of the bone particles (>= 1; the paper uses 10 on its OSSO cloud)."""
    settle_time_s: Union[float, Literal["inherit"], None] = _option("inherit", servo=True, gt=0)
    """This avatar's pose servo (see ``sim.settle_time_s``): its time constant [s], e.g. a stiff pusher
    (0.05) and a compliant body it pushes (0.4) in one scene; ``inherit`` = ``sim.settle_time_s``; null =
    no servo for this avatar: ``pose_tracking_gain`` and ``response_damping`` (this avatar's, else the
    ``sim`` ones: 0 and 0 whenever ``sim.settle_time_s`` is set), the paper's free response by default."""
    pose_tracking_gain: Union[float, Literal["inherit"]] = _option("inherit", servo=True, ge=0, le=1)
    """This avatar's ``sim.pose_tracking_gain`` (``inherit`` = the ``sim`` one), in [0, 1]; only without a
    servo for this avatar (its ``settle_time_s`` null, or inherited null)."""
    response_damping: Union[float, Literal["inherit"]] = _option("inherit", servo=True, ge=0, lt=1)
    """This avatar's ``sim.response_damping`` (``inherit`` = the ``sim`` one), in [0, 1); only without a
    servo for this avatar."""
    response_time_s: Union[float, Literal["inherit"], None] = _option("inherit", servo=True, gt=0)
    """This avatar's ``sim.response_time_s`` [s] (``inherit`` = the ``sim`` one; null = none for this
    avatar): how fast its response to a contact is damped within a frame."""


@dataclass
class MotionConfig:
    type: Literal["procedural", "bvh", "anny_walk", "amass"] = "procedural"
    """Motion source: ``procedural`` (keyframed in code), ``bvh`` (a mocap clip at ``path``, retargeted
    by ``joint_map``), ``anny_walk`` (Anny's shipped walk cycle) or ``amass`` (an AMASS SMPL-X / SMPL-H ``.npz``
    at ``path``, for an ``smplx`` avatar; ``params``: ``start_frame``, ``end_frame``, ``yaw_deg``, ``end``,
    ``heading``: facing|keep, ``ground``: contact|none)."""
    name: str = "kick"
    """Procedural motion name (``kick``, ``idle``, ...)."""
    path: Optional[str] = _option(None, relative_path=True)
    """Motion file (BVH, AMASS .npz) for file-based motion types; a relative path is taken from the config's folder."""
    joint_map: dict = field(default_factory=dict)
    """Source joint name -> rig joint name, for retargeting file motions (empty = the shipped CMU -> Anny
    map for CMU names, else matched by names and hierarchy: CMU, CMU ASF, Mixamo, SMPL, Biped, Unreal;
    ``gaussians.motion.joint_matching``; the map used is in ``metrics.json``)."""
    params: dict = field(default_factory=dict)
    """Parameters of the motion: procedural (e.g. ``{side: right, duration_s: 2.5}``), ``bvh``
    (``start_frame``, ``end_frame``, ``yaw_deg``, ``end``: hold|loop; ``finger_max_deg`` [90] and ``finger_max_dps``
    [1000]: how far from the clip's reference pose and how fast a finger or thumb joint may turn, 0 = fingers
    ignored, null = unlimited), ``anny_walk`` (``speed``, ``cycles``)."""


@dataclass
class ObjectConfig:
    DEFAULT_YOUNGS_MODULUS_PA = 1.0e4

    type: Literal["sphere", "box", "capsule", "ply"] = "sphere"
    """Object shape: ``sphere``, ``box``, ``capsule`` (made of Gaussians, ``gaussians.make_*``) or ``ply``
    (any 3DGS PLY at ``path``, filled from its Gaussians, ``gaussians.load_ply_object``)."""
    name: Optional[str] = None
    """Name in metrics and logs (default: ``<type><index>``)."""
    path: Optional[str] = _option(None, relative_path=True)
    """``ply``: the Gaussian PLY file (INRIA layout); a relative path is taken from the config's folder."""
    radius_m: float = _option(0.11, gt=0)
    """Sphere and capsule radius [m]."""
    size_m: Vec3 = (0.2, 0.2, 0.2)
    """Box edge lengths [m]."""
    length_m: float = _option(0.2, ge=0)
    """Capsule: length of the cylinder part [m] (>= 0; the capsule is ``length_m + 2 radius_m`` long)."""
    axis: Vec3 = (0.0, 1.0, 0.0)
    """Capsule: direction of its axis (normalised; then turned by ``rotation_deg``)."""
    rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    """Box, capsule and ``ply`` orientation: xyz Euler angles [deg], about world x first, then y, then z
    (with y up: pitch, yaw, roll); not for spheres."""
    scale: float = _option(1.0, gt=0)
    """``ply``: uniform scale (file units -> metres), about the object's bounding-box centre."""
    up_axis: Literal["+y", "-y", "+z", "-z", "+x", "-x"] = "+y"
    """``ply``: the file axis that points up, turned onto world +y before ``rotation_deg`` (``-y`` for
    trained scenes in COLMAP / OpenCV coordinates, ``+z`` for z-up exports)."""
    min_opacity: float = _option(0.05, ge=0, lt=1)
    """``ply``: Gaussians below this opacity (floaters, fuzz) are dropped, in [0, 1)."""
    mass_kg: float = _option(0.5, gt=0)
    """Total mass [kg]; sets the density."""
    model: MaterialModel = "fixed_corotated"
    """Constitutive model (see ``sim.materials``; ``von_mises``: elastoplastic, set ``yield_stress_pa``)."""
    yield_stress_pa: float = _option(0.0, ge=0)
    """``von_mises`` only: yield stress [Pa], the bound on the norm of the deviatoric Kirchhoff stress
    (``sqrt(2/3)`` times a uniaxial yield stress); strain beyond it is permanent. 0 = elastic."""
    youngs_modulus_pa: Optional[float] = _option(None, ge=0)
    """Young's modulus [Pa]; None: from ``wave_speed_mps`` if given, else 1e4 Pa."""
    wave_speed_mps: Optional[float] = _option(None, gt=0)
    """Instead of ``youngs_modulus_pa``: the object's bar wave speed ``sqrt(E / rho)`` [m/s], which sets
    ``E = rho c^2`` from its density (``rho = mass_kg / volume``). The modulus then follows the mass: a
    heavier object of the same size is as much stiffer, so it is as hard for its weight (the same contact
    time) instead of a denser, softer cushion. Give one of the two."""
    poisson_ratio: float = _option(0.3, ge=0, lt=0.5)
    """Poisson's ratio, in [0, 0.5)."""
    position_m: Optional[Vec3] = None
    """Centre [m] (for ``ply``, of the bounding box of its Gaussians); None puts the object on the ground
    (its centre at its half-height) in the kick's path (the kicking foot's contact point)."""
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    """Initial velocity [m/s]."""
    color: Vec3 = (0.9, 0.45, 0.1)
    """Base colour (linear RGB in [0, 1]); not for ``ply`` (the file's colours)."""
    num_gaussians: int = _option(1500, gt=0)
    """Surface Gaussians of the object (about, for boxes and capsules); not for ``ply`` (the file's)."""

    def youngs_modulus(self, density_kgpm3: float) -> float:
        """The object's Young's modulus [Pa] at its density [kg/m^3] (see ``wave_speed_mps``)."""
        if self.youngs_modulus_pa is not None:
            return float(self.youngs_modulus_pa)
        if self.wave_speed_mps is not None:
            return float(density_kgpm3) * float(self.wave_speed_mps) ** 2
        return self.DEFAULT_YOUNGS_MODULUS_PA


def _auto_none(value):
    """``substeps``: ``"auto"`` -> None (chosen per frame), else the integer."""
    return None if value == "auto" else int(value)


def _ground_y(value: bool) -> float:
    """``ground``: the ground plane's height [m], -inf for none."""
    return 0.0 if value else float("-inf")


@dataclass
class SimConfig:
    method: Literal["decoupled", "basic", "no_stress"] = "decoupled"
    """F update: ``decoupled`` (F <- (I + dt grad v)(I + dt grad v_k)^-1 F), ``basic`` ((I + dt grad v) F)
    or ``no_stress`` (the avatar carries no elastic stress: the paper's ablation)."""
    transfer: Literal["apic", "pic"] = _option("apic", solver="transfer")
    """Particle-grid transfer: ``apic`` (affine, conserves angular momentum) or ``pic`` (for comparison)."""
    dx_m: float = _option(0.025, scene=True, gt=0)
    """Grid spacing [m]."""
    fill_spacing_m: Optional[float] = _option(None, scene=True, gt=0)
    """Interior particle spacing [m]; None = dx_m / 2."""
    frame_dt_s: float = _option(1.0 / 30.0, solver="frame_dt", scene=True, gt=0)
    """Frame duration [s]."""
    frames: int = _option(75, scene=True, gt=0)
    """Frames to simulate."""
    substeps: Union[int, Literal["auto"]] = _option("auto", solver="substeps", convert=_auto_none)
    """Substeps per frame, or ``auto`` (per frame, from CFL and the elastic wave speed)."""
    cfl: float = _option(0.5, solver="cfl", gt=0)
    """Auto substeps: fraction of a cell a particle may move per substep."""
    wave_safety: float = _option(0.4, solver="wave_safety", gt=0)
    """Auto substeps: time step as a fraction of dx / c, c = sqrt((lam + 2 mu) / rho)."""
    gravity_mps2: Vec3 = _option((0.0, -9.81, 0.0), solver="gravity", convert=tuple)
    """Gravity [m/s^2]."""
    avatar_gravity: bool = _option(False, scene=True)
    """Whether gravity acts on avatars (the pose sequence carries no torques to hold the body up)."""
    ground: bool = _option(True, solver="ground_y", convert=_ground_y, scene=True)
    """Collide with the ground plane y = 0 (false: no ground, e.g. for the paper's no-contact protocol)."""
    ground_friction: float = _option(0.5, solver="ground_friction", ge=0)
    """Coulomb friction coefficient of the ground plane."""
    pose_recovery_alpha: float = _option(0.0, solver="pose_recovery_alpha", ge=0, le=1)
    """Blend of the kinematic velocity toward the simulated pose, in [0, 1]."""
    bone_pose_recovery_alpha: Optional[float] = _option(None, solver="bone_pose_recovery_alpha", ge=0, le=1)
    """The same blend for bone particles (None = pose_recovery_alpha); 1 puts them back onto their
    bone's rigid fit every frame."""
    pose_tracking_gain: float = _option(0.0, solver="pose_tracking_gain", ge=0, le=1)
    """Fraction of the recovered skeleton's deviation from the target pose removed per frame, in [0, 1]
    (0 = impacts change the pose for good, as in the paper; e.g. 0.1 pulls it back within ~1 s)."""
    ground_on_response: bool = _option(True, solver="ground_on_response")
    """(decoupled) The ground acts on the physical response of driven mass (its velocity minus the
    commanded one), not on the commanded motion itself: a foot that lands where its pose puts it is
    not stopped early by the ground nodes under it. False = the plain velocity meets the ground (the
    reference implementation)."""
    response_damping: float = _option(0.0, solver="response_damping", ge=0, lt=1)
    """Fraction of a driven particle's physical response (its velocity minus the commanded one: what an
    impact or stress added) removed per frame, in [0, 1). 0 = a response persists until stress undoes it
    (the paper); e.g. 0.1 lets a body that was hit, or that carries a lagging soft region, settle back
    instead of drifting."""
    settle_time_s: Optional[float] = _option(0.15, solver="settle_time_s", gt=0)
    """Time constant [s] of a critically damped pose servo on the recovered skeleton (replaces
    ``pose_tracking_gain`` and ``response_damping``, which must then be 0): per frame the deviation from
    the pose and the physical response both shrink by ``exp(-frame_dt / settle_time_s)``, so after a
    contact the avatar returns to its motion within a few time constants instead of drifting, and a
    planted foot stays put. null = the two fractions as given (0 and 0: the paper's free response). An
    avatar's own ``avatar.settle_time_s`` overrides it for that avatar (a stiff pusher, a compliant target)."""
    response_time_s: Optional[float] = _option(None, solver="response_time_s", gt=0)
    """Time constant [s] with which a driven particle's physical response (velocity and affine velocity
    minus the commanded ones) decays in every substep: the drive's stiffness on a contact's own time
    scale, which the per-frame servo above cannot give. A limb that is hit deflects by about
    ``impulse * tau / limb mass`` and is not carried off within the first frame; e.g. 0.01 keeps a
    kicking foot on its pose through the impact. Attenuated regions keep their free response (a soft
    belly still jiggles). Acts with ``sim.method: decoupled`` and ``exact_kinematics`` only (the other
    methods run without it, so one config compares them). null = off (the paper)."""
    max_bone_deviation_deg: float = _option(10.0, solver="max_bone_deviation_deg", ge=0)
    """Largest rotation [deg] by which a recovered bone may leave the rotation commanded for the frame
    just simulated (0 = unlimited): keeps a bone whose particles an impact scattered from flipping."""
    contact: Literal["shared", "multi_field"] = _option("shared", scene=True)
    """Body contact: ``shared`` (one physics grid, sticky) or ``multi_field`` (a field per avatar and
    object; bodies meet without tension and can separate)."""
    contact_friction: float = _option(0.0, solver="contact_friction", ge=0)
    """Coulomb friction coefficient between bodies with ``multi_field`` contact (0 = free slip)."""
    exact_kinematics: bool = _option(True, solver="exact_kinematics")
    """Decoupled only: driven particles follow their own commanded velocity plus the physical response."""
    kinematic_interpolation: Literal["frame", "substep"] = _option("frame", solver="kinematic_interpolation")
    """``frame``: one kinematic velocity per frame (the reference); ``substep``: the target pose is
    interpolated per substep (joint rotations slerped about their heads), so limbs follow arcs."""
    max_speed_mps: float = _option(100.0, solver="max_speed_mps", gt=0)
    """A particle faster than this [m/s], or NaN/Inf in x, v or F, stops the run with an error naming the
    frame, substep, particle and its body region or object."""
    active_region: Optional[bool] = _option(None, solver="active_region")
    """Limit the grid work (clearing, grid update) to the bounding box of the nodes particles occupy,
    found on the device every substep; the results equal the whole-grid version (false). null
    (default): on (1.56x faster per substep on the CPU; on an H200 1.36x at AG scale, 1.26x for the default
    scene)."""
    kinematic_gradient: Literal["grid", "analytic"] = _option("grid", solver="kinematic_gradient")
    """(decoupled) ``grid``: grad v_k from the kinematic grid (the method); ``analytic``: an ablation without the
    kinematic grid, grad v_k from the bones' transforms and the skinning weights per particle."""
    cuda_block_dim: Optional[Literal[32, 64, 128, 256, 512, 1024]] = _option(None, solver="cuda_block_dim")
    """Threads per block of the particle kernels (P2G, G2P) on CUDA; null (default): 256, fewer for scenes too
    small to give every multiprocessor 4 blocks. A tuning knob: results do not depend on it."""
    shared_scatter: bool = _option(False, solver="shared_scatter")
    """(CUDA) P2G sums each thread block's particles in shared memory first where they fit a window of nodes, then
    adds each node once; off by default until it is timed on a GPU. A tuning knob: results equal the
    particle-by-particle scatter's up to float summation order."""
    skip_idle: bool = _option(True, solver="skip_idle")
    """Simulate per frame only the bodies that need it: an avatar alone (nothing within 4 grid cells of
    its path through the frame), settled (within ``skip_idle_tolerance_m`` of its pose) and not stopped
    by the ground moves by LBS alone; an object at rest with nothing near sleeps, one in free flight
    moves ballistically; a frame with nothing to simulate runs no substep. ``metrics.json`` ``skip_idle`` says which bodies each frame simulated.
    Decoupled method only; false: every body, every frame."""
    skip_idle_tolerance_m: float = _option(1.0e-3, solver="skip_idle_tolerance_m", gt=0)
    """Largest deviation [m] from its pose of an avatar that is skipped (what it jumps when skipping
    starts), and the most an object may move over 10 frames and still sleep."""
    cpu_threads: Optional[int] = _option(None, solver="cpu_threads", ge=1, le=64)
    """CPU only: threads of the simulation's kernels (Warp's CPU kernels use one core each): G2P runs as this
    many chunks of the particles, the grid clear and update as 4 slabs of the active box, each on a thread;
    results do not depend on it. null: the usable cores (``$PIAVATAR_SIM_WORKERS`` if set); 1: no threads.
    Ignored on CUDA."""
    checkpoint_every_frames: Optional[int] = _option(None, ge=0)
    """Write a checkpoint (``OUT/.checkpoint/``: solver state, tracks, video so far) every this many frames,
    so that ``--resume`` continues a killed or interrupted run; null (default): about every 60 s of wall
    time; 0: never."""
    domain_margin_m: float = _option(0.5, scene=True, gt=0)
    """Free space around the scene's initial bounding box (sides and top) [m]."""
    domain_lower_m: Optional[OptionalVec3] = _option(None, scene=True)
    """Extend the domain down to these coordinates [m] (per axis; null on an axis: bounding box minus
    the margin). The domain is never made smaller than box + margin. With the ground on, the floor
    stays at y = 0, so the y entry must be null."""
    domain_upper_m: Optional[OptionalVec3] = _option(None, scene=True)
    """Extend the domain up to these coordinates [m] (per axis; null on an axis: bounding box plus the
    margin), e.g. ``[null, null, 4.0]`` so a kicked ball rolls 4 m along +z before the wall stops it."""
    device: str = "auto"
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N``."""


@dataclass
class RegionMaterialConfig:
    """One entry of ``material.regions``: what that body region overrides (unset keys keep the avatar's)."""

    model: Optional[MaterialModel] = None
    """Constitutive model of the region."""
    youngs_modulus_pa: Optional[float] = _option(None, ge=0)
    """Young's modulus [Pa]."""
    poisson_ratio: Optional[float] = _option(None, ge=0, lt=0.5)
    """Poisson's ratio."""
    density_kgpm3: Optional[float] = _option(None, gt=0)
    """Density [kg/m^3]."""
    kinematic_attenuation: Optional[float] = _option(None, ge=0, le=1)
    """The drive of the region is weakened by this factor, so it follows by stress (the paper's soft belly)."""
    yield_stress_pa: Optional[float] = _option(None, ge=0)
    """``von_mises``: yield stress [Pa] (see ``ObjectConfig``)."""


@dataclass
class MaterialConfig:
    model: MaterialModel = "fixed_corotated"
    """Avatar constitutive model (see ``sim.materials``)."""
    youngs_modulus_pa: float = _option(1.0e5, ge=0)
    """Avatar Young's modulus [Pa]."""
    poisson_ratio: float = _option(0.35, ge=0, lt=0.5)
    """Avatar Poisson's ratio, in [0, 0.5)."""
    density_kgpm3: float = _option(1000.0, gt=0)
    """Avatar density [kg/m^3]."""
    bone_youngs_modulus_pa: Optional[float] = _option(None, ge=0)
    """Young's modulus of the bone particles [Pa]; None = the avatar's."""
    regions: dict = field(default_factory=dict)
    """Per body region overrides of ``model``, ``youngs_modulus_pa``, ``poisson_ratio``, ``density_kgpm3``,
    ``yield_stress_pa`` (for ``von_mises``; see ``ObjectConfig``) and ``kinematic_attenuation``
    (0..1: the drive of that region is weakened so it follows by stress, the paper's soft belly)
    (regions: torso, head, left_arm, right_arm, left_leg, right_leg, belly, other: a particle's region
    is its most-weighted joint's, and ``belly`` is the front of the torso between the hips and the chest;
    ``torso`` covers the belly too unless ``belly`` has its own entry; garments: shirt, shorts, shoes,
    hair, from the avatar's own segmentation (Anny's outfit), the surface Gaussians and the filling within
    1.5 fill spacings under them, overriding the body region's entry; ``gaussians.avatars.regions``), e.g. ``{belly: {youngs_modulus_pa: 2.0e4, kinematic_attenuation: 0.5}}``.
    Bone particles keep the bone modulus."""


@dataclass
class CameraConfig:
    name: str = "front"
    """Camera name (the video is ``<name>.mp4`` for extra cameras, ``video.mp4`` for the first)."""
    type: Literal["static", "orbit", "follow"] = "static"
    """``static`` (fixed at ``eye_m`` / framed automatically), ``orbit`` (circles ``center_m`` at
    ``azimuth_speed_dps``) or ``follow`` (keeps ``offset_m`` from the smoothed root of ``avatar``)."""
    eye_m: Optional[Vec3] = None
    """``static``: camera position [m]; None frames the scene automatically."""
    target_m: Optional[Vec3] = None
    """``static``: look-at point [m]; None = the scene's centre."""
    up: Vec3 = (0.0, 1.0, 0.0)
    """Up direction."""
    fov_deg: float = _option(40.0, ge=1, le=170)
    """Vertical field of view [deg] (unused when ``fx``/``fy`` are given)."""
    fx: Optional[float] = _option(None, gt=0)
    """Horizontal focal length [px], > 0; overrides ``fov_deg`` (alone it sets ``fy`` too)."""
    fy: Optional[float] = _option(None, gt=0)
    """Vertical focal length [px], > 0; overrides ``fov_deg`` (alone it sets ``fx`` too)."""
    cx: Optional[float] = None
    """Principal point x [px] (pixel centres at i + 0.5); None = ``width / 2``."""
    cy: Optional[float] = None
    """Principal point y [px]; None = ``height / 2``."""
    center_m: Optional[Vec3] = None
    """``orbit``: orbit centre and look-at point [m]; None = the centre of the scene's camera points."""
    radius_m: Optional[float] = _option(None, gt=0)
    """``orbit``: distance from ``center_m`` [m], > 0; None = far enough to see the whole scene."""
    azimuth_deg: float = 0.0
    """``orbit``: azimuth at frame 0 [deg] about ``up``; 0 = the +z side, 90 = the +x side."""
    elevation_deg: float = _option(15.0, gt=-90, lt=90)
    """``orbit``: elevation above the horizontal [deg], in (-90, 90)."""
    azimuth_speed_dps: float = 30.0
    """``orbit``: azimuth rate [deg/s]; the azimuth advances by this times ``sim.frame_dt_s`` per frame."""
    avatar: int = _option(0, ge=0, note=' (an avatar index)')
    """``follow``: index of the tracked avatar (its simulated root joint)."""
    offset_m: Optional[Vec3] = None
    """``follow``: camera position relative to the smoothed root [m]; None = from the front-right,
    slightly above (as the static camera), far enough to see the avatar's first frame."""
    smoothing: float = _option(0.8, ge=0, lt=1)
    """``follow``: fraction of the previous tracked position kept per frame, in [0, 1); 0 = none."""


@dataclass
class ExportPlyConfig:
    """``render.export_ply``: the deformed Gaussians as INRIA-layout 3DGS PLYs (``pipeline.export``)."""

    every: int = _option(0, ge=0)
    """Write every this many frames into ``OUT/ply/<avatar or object>/<frame>.ply`` (0: none)."""
    what: Literal["surface", "all"] = "surface"
    """``surface``: the avatars' Gaussians; ``all``: the objects' too."""


@dataclass
class RenderConfig:
    enabled: bool = True
    """Render frames and write the video."""
    width: int = _option(512, gt=0)
    """Image width [px]."""
    height: int = _option(512, gt=0)
    """Image height [px]."""
    cameras: list[CameraConfig] = field(default_factory=lambda: [CameraConfig()])
    """Cameras; the first one writes ``video.mp4``."""
    background: Vec3 = (1.0, 1.0, 1.0)
    """Background colour (RGB in [0, 1])."""
    ground: bool = True
    """Draw the ground plane (y = 0) as a checkerboard of flat Gaussians under the scene."""
    ground_tile_m: float = _option(0.25, gt=0)
    """Checkerboard tile size [m]."""
    gallery: bool = True
    """Also write ``gallery.png``: the first, middle and last frame of every camera."""
    save_frames: bool = False
    """Also write every frame as ``frames/<camera>/<frame>.png``."""
    export_ply: ExportPlyConfig = field(default_factory=ExportPlyConfig)
    """Per-frame Gaussian export (``--export-ply``: every frame), with or without rendering."""
    export_particles: int = _option(0, ge=0)
    """Write the simulation particles (surface, interior, bone, object; velocity, label, Kirchhoff stress
    norm) every this many frames as point-cloud PLYs into ``OUT/particles/<frame>.ply`` (0: none;
    ``--export-particles``: every frame), for debugging."""


@dataclass
class EvalConfig:
    frames: Optional[list[int]] = None
    """Frames at which metrics are computed; None = every 10th frame (and the last)."""
    image_metrics: bool = True
    """At the evaluated frames that are rendered, also compare the first avatar's image from its simulated
    Gaussians with the image of its LBS target, per camera (silhouette IoU, PSNR over the silhouettes;
    ``pipeline.image_fidelity``): two extra renders per camera and evaluated frame."""


@dataclass
class AvatarEntryConfig:
    """One avatar of a scene with several: its body and its motion (the ``avatar`` and ``motion``
    sections, nested)."""

    avatar: AvatarConfig = field(default_factory=AvatarConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)


@dataclass
class Config:
    name: Optional[str] = None
    """Run name (default: the config file's stem)."""
    avatar: AvatarConfig = field(default_factory=AvatarConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    avatars: list[AvatarEntryConfig] = field(default_factory=list)
    """Several avatars, each ``{avatar: {...}, motion: {...}}`` with its own kinematic grid (place them
    apart with ``avatar.position_m`` / ``yaw_deg``); when given, the ``avatar`` and ``motion`` sections
    must be left out. Empty = the one avatar of ``avatar`` + ``motion``."""
    objects: list[ObjectConfig] = field(default_factory=list)
    sim: SimConfig = field(default_factory=SimConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def avatar_entries(self) -> list[tuple[AvatarConfig, MotionConfig]]:
        """``(avatar, motion)`` of every avatar of the scene (``avatars``, or the one ``avatar`` + ``motion``)."""
        return [(e.avatar, e.motion) for e in self.avatars] if self.avatars else [(self.avatar, self.motion)]

    def eval_frames(self) -> list[int]:
        """The frames (0..sim.frames) at which metrics are computed."""
        if self.eval.frames is not None:
            return sorted(set(self.eval.frames))
        frames = list(range(10, self.sim.frames + 1, 10))
        if not frames or frames[-1] != self.sim.frames:
            frames.append(self.sim.frames)
        return frames


#: The avatar keys that override the ``sim`` key of the same name for that avatar (``_option(servo=True)``).
AVATAR_SERVO_KEYS = tuple(f.name for f in dataclasses.fields(AvatarConfig) if f.metadata.get("servo"))


def avatar_servo(avatar: AvatarConfig) -> dict:
    """The avatar's servo overrides (its ``AVATAR_SERVO_KEYS`` not left at ``inherit``), a
    ``SolverOptions.rig_servo`` entry."""
    return {k: getattr(avatar, k) for k in AVATAR_SERVO_KEYS if getattr(avatar, k) != "inherit"}


def solver_options(cfg: "Config") -> dict:
    """``sim.SolverOptions`` keyword arguments from the config's ``sim`` section (all but ``method``),
    derived from the fields' metadata (``_option(solver=..., convert=...)``), and ``rig_servo`` from the
    avatars' servo overrides (avatar ``i`` drives rig ``i``; ``()`` when no avatar has one)."""
    out = {}
    for f in dataclasses.fields(SimConfig):
        if "solver" in f.metadata:
            convert = f.metadata["convert"] or (lambda v: v)
            out[f.metadata["solver"]] = convert(getattr(cfg.sim, f.name))
    servo = tuple(avatar_servo(a) for a, _ in cfg.avatar_entries())
    out["rig_servo"] = servo if any(servo) else ()
    return out


#: The ``sim`` keys that change the prepared scene (``pipeline.cache``), from the fields' metadata.
SCENE_KEYS = tuple(f.name for f in dataclasses.fields(SimConfig) if f.metadata.get("scene"))


# ---------------------------------------------------------------------------------------- loading


def _type_name(tp) -> str:
    if typing.get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _convert(value: Any, tp, key: str, errors: list[str]) -> Any:
    """Check ``value`` against the annotation ``tp``; return the converted value (or None on error)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        last: list[str] = []
        for a in args:
            if a is type(None):
                continue
            trial: list[str] = []
            out = _convert(value, a, key, trial)
            if not trial:
                return out
            last = trial
        if len([a for a in args if a is not type(None)]) == 1:
            errors.extend(last)
        else:
            errors.append(f"{key}: must be " + " or ".join(_type_name(a) for a in args if a is not type(None)) + f", got {value!r}")
        return None
    if origin is Literal:
        if value not in args:
            errors.append(f"{key}: must be one of {', '.join(repr(a) for a in args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            errors.append(f"{key}: must be a mapping, got {type(value).__name__}")
            return None
        return _build(tp, value, key, errors)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            errors.append(f"{key}: must be a list of {len(args)} numbers, got {value!r}")
            return None
        return tuple(_convert(v, a, f"{key}[{i}]", errors) for i, (v, a) in enumerate(zip(value, args)))
    if origin is list:
        if not isinstance(value, (list, tuple)):
            errors.append(f"{key}: must be a list, got {type(value).__name__}")
            return None
        return [_convert(v, args[0], f"{key}[{i}]", errors) for i, v in enumerate(value)]
    if tp is dict:
        if not isinstance(value, dict):
            errors.append(f"{key}: must be a mapping, got {type(value).__name__}")
        return dict(value) if isinstance(value, dict) else None
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            if isinstance(value, str):
                try:
                    return float(value)  # YAML 1.1 reads "1e5" as a string
                except ValueError:
                    pass
            errors.append(f"{key}: must be a number, got {value!r}")
            return None
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{key}: must be an integer, got {value!r}")
            return None
        return value
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{key}: must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{key}: must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported annotation {tp} at {key}")


def _build(cls, data: dict, prefix: str, errors: list[str]):
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            errors.append(f"{prefix + '.' if prefix else ''}{k}: unknown key; allowed keys are {', '.join(sorted(names))}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _convert(data[f.name], hints[f.name], f"{prefix + '.' if prefix else ''}{f.name}", errors)
    try:
        return cls(**kwargs)
    except TypeError as e:  # pragma: no cover - only when errors already hold the cause
        errors.append(f"{prefix}: {e}")
        return None


def _validate_motion(m: MotionConfig, key: str, errors: list[str]) -> None:
    for kind, what in (("bvh", "a .bvh file"), ("amass", "an AMASS .npz")):
        if m.type == kind and not m.path:
            errors.append(f"{key}.path: required for {key}.type '{kind}' ({what})")
        elif m.type == kind and not Path(m.path).is_file():
            errors.append(f"{key}.path: {m.path} does not exist")


def _validate_avatar(a: AvatarConfig, key: str, errors: list[str]) -> None:
    if a.type == "smplx" and not a.model_path:
        errors.append(f"{key}.model_path: required for avatar.type 'smplx' (your SMPL-X model file or folder)")
    elif a.type == "smplx" and not Path(a.model_path).exists():
        errors.append(f"{key}.model_path: {a.model_path} does not exist")
    if a.type == "ply":
        for name in ("path", "template"):
            value = getattr(a, name)
            if name == "template" and value in (None, "auto"):
                continue  # fitted automatically
            if value is None:
                errors.append(f"{key}.{name}: must be set for avatar.type 'ply', got None")
            elif not Path(value).exists():
                errors.append(f"{key}.{name}: {value} does not exist")
        if a.path is not None and not str(a.path).lower().endswith(".ply"):
            errors.append(f"{key}.path: must be a .ply file for avatar.type 'ply', got {a.path}")
    if a.ply_transform is not None:
        m = a.ply_transform
        if len(m) != 4 or any(len(row) != 4 for row in m):
            errors.append(f"{key}.ply_transform: must be a 4x4 matrix (4 rows of 4 numbers), got {m}")
    if a.bone_meshes is not None and not Path(a.bone_meshes).exists():
        errors.append(f"{key}.bone_meshes: {a.bone_meshes} does not exist (a folder of per-bone meshes or a .glb)")


def _validate_servo(a: AvatarConfig, s: SimConfig, key: str, errors: list[str]) -> None:
    """An avatar's own fractions only where it has no servo (its ``settle_time_s``, else the ``sim`` one)."""
    own = a.settle_time_s != "inherit"
    tau = a.settle_time_s if own else s.settle_time_s
    given = {k: getattr(a, k) for k in ("pose_tracking_gain", "response_damping") if getattr(a, k) not in ("inherit", 0)}
    if servo_conflict(tau, *given.values()):
        source = f"{key}.settle_time_s" if own else "sim.settle_time_s"
        for name, value in given.items():
            errors.append(f"{key}.{name}: set by the pose servo ({source} = {tau}); must be 0 or inherit, or turn "
                          f"the servo off with {key}.settle_time_s: null, got {value}")


def _validate_regions(regions: dict, errors: list[str]) -> None:
    """``material.regions``: known region names, each entry a ``RegionMaterialConfig`` (normalised in place:
    numbers as floats, unset keys left out)."""
    from gaussians.avatars.regions import REGION_NAMES

    for region, values in list(regions.items()):
        key = f"material.regions.{region}"
        if region not in REGION_NAMES:
            errors.append(f"{key}: unknown region; allowed: {', '.join(REGION_NAMES)}")
            continue
        if not isinstance(values, dict):
            names = ", ".join(f.name for f in dataclasses.fields(RegionMaterialConfig))
            errors.append(f"{key}: must be a mapping of {names}, got {values!r}")
            continue
        entry = _build(RegionMaterialConfig, values, key, errors)
        if entry is not None:
            _check_ranges(entry, key + ".", errors)
            regions[region] = {k: v for k, v in dataclasses.asdict(entry).items() if v is not None}


def _entries_with_keys(cfg: Config) -> list[tuple[str, AvatarConfig, MotionConfig]]:
    """``(key prefix, avatar, motion)`` of every avatar: ``("", avatar, motion)`` or ``("avatars[i].", ...)``."""
    return [(f"avatars[{i}]." if cfg.avatars else "", a, m) for i, (a, m) in enumerate(cfg.avatar_entries())]


def _validate(cfg: Config, errors: list[str]) -> None:
    """Ranges (from the fields' metadata), then the rules that tie keys together."""
    _check_ranges(cfg, "", errors)
    s = cfg.sim
    if s.ground and s.domain_lower_m is not None and s.domain_lower_m[1] is not None:
        errors.append(f"sim.domain_lower_m[1]: the ground (sim.ground: true) is the domain's floor at y = 0; "
                      f"must be null, got {s.domain_lower_m[1]}")
    if s.domain_lower_m is not None and s.domain_upper_m is not None:
        for axis, (lo, hi) in enumerate(zip(s.domain_lower_m, s.domain_upper_m)):
            if lo is not None and hi is not None and not lo < hi:
                errors.append(f"sim.domain_lower_m[{axis}]: must be below sim.domain_upper_m[{axis}], got {lo} >= {hi}")
    if isinstance(s.substeps, int) and s.substeps < 1:
        errors.append(f"sim.substeps: must be >= 1 or 'auto', got {s.substeps}")
    if servo_conflict(s.settle_time_s, s.pose_tracking_gain, s.response_damping):
        errors.append(f"sim.settle_time_s: sets pose_tracking_gain and response_damping itself; leave those 0, got "
                      f"sim.pose_tracking_gain={s.pose_tracking_gain}, sim.response_damping={s.response_damping}")
    if s.device not in ("auto", "cpu", "cuda") and not s.device.startswith("cuda:"):
        errors.append(f"sim.device: must be auto, cpu, cuda or cuda:N, got {s.device!r}")
    for prefix, _, motion in _entries_with_keys(cfg):
        _validate_motion(motion, prefix + "motion", errors)
    _validate_regions(cfg.material.regions, errors)
    for prefix, avatar, _ in _entries_with_keys(cfg):
        _validate_avatar(avatar, prefix + "avatar", errors)
        _validate_servo(avatar, s, prefix + "avatar", errors)
    for i, o in enumerate(cfg.objects):
        if o.youngs_modulus_pa is not None and o.wave_speed_mps is not None:
            errors.append(f"objects[{i}].wave_speed_mps: give either youngs_modulus_pa or wave_speed_mps (it sets the "
                          f"modulus from the density), got both ({o.youngs_modulus_pa} Pa, {o.wave_speed_mps} m/s); "
                          f"set objects.{i}.wave_speed_mps=null to fix the modulus")
        if any(v <= 0 for v in o.size_m):
            errors.append(f"objects[{i}].size_m: must be > 0 on every axis, got {o.size_m}")
        if all(v == 0 for v in o.axis):
            errors.append(f"objects[{i}].axis: must be a non-zero direction, got {o.axis}")
        if o.type == "sphere" and any(v != 0 for v in o.rotation_deg):
            errors.append(f"objects[{i}].rotation_deg: must be (0, 0, 0) for type 'sphere' (boxes, capsules and ply "
                          f"objects turn), got {o.rotation_deg}")
        if o.type == "ply":
            if o.path is None:
                errors.append(f"objects[{i}].path: must be set for type 'ply' (a Gaussian .ply file), got None")
            elif not Path(o.path).is_file():
                errors.append(f"objects[{i}].path: {o.path} does not exist (a Gaussian .ply file)")
            elif not str(o.path).lower().endswith(".ply"):
                errors.append(f"objects[{i}].path: must be a .ply file for type 'ply', got {o.path}")
    r = cfg.render
    if r.width * r.height > 1920 * 1080 or max(r.width, r.height) > 1920:
        errors.append(f"render.width/height: at most 1920x1080, got {r.width}x{r.height}")
    if not r.cameras:
        errors.append("render.cameras: must list at least one camera")
    names = [c.name for c in r.cameras]
    if len(set(names)) != len(names):
        errors.append(f"render.cameras: names must be unique, got {names}")
    for i, c in enumerate(r.cameras):
        key = f"render.cameras[{i}]"
        only = {"eye_m": "static", "target_m": "static", "center_m": "orbit", "radius_m": "orbit", "offset_m": "follow"}
        for name, kind in only.items():
            if getattr(c, name) is not None and c.type != kind:
                errors.append(f"{key}.{name}: only for type '{kind}', got type '{c.type}'")
    if cfg.eval.frames is not None:
        bad = [f for f in cfg.eval.frames if not 0 <= f <= s.frames]
        if bad:
            errors.append(f"eval.frames: must lie in [0, sim.frames={s.frames}], got {bad}")


def config_from_dict(data: dict | None, source: str = "<dict>") -> Config:
    """Build and validate a ``Config``; raises ``ConfigError`` listing every problem."""
    errors: list[str] = []
    data = data or {}
    if isinstance(data, dict) and data.get("avatars") and ("avatar" in data or "motion" in data):
        errors.append("avatars: give either the avatar and motion sections (one avatar) or avatars (a list of "
                      "{avatar, motion}), got both")
    cfg = _build(Config, data, "", errors)
    if not errors:
        _validate(cfg, errors)
    if errors:
        raise ConfigError(f"invalid config {source}:\n  " + "\n  ".join(errors))
    return cfg


def config_to_dict(cfg: Config) -> dict:
    """A plain dict (lists for tuples) suitable for YAML."""

    def plain(v):
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    out = plain(dataclasses.asdict(cfg))
    if cfg.avatars:  # one way of giving the avatars only (see Config.avatars)
        del out["avatar"], out["motion"]
    else:
        del out["avatars"]
    return out


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``key.path=value`` overrides (values parsed as YAML) to a raw config dict, in place."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: must look like key.path=value")
        path, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        keys = path.strip().split(".")
        node: Any = data
        for i, k in enumerate(keys[:-1]):
            nxt = keys[i + 1]
            if isinstance(node, list):
                if not k.isdigit() or int(k) >= len(node):
                    raise ConfigError(f"--set {path}: {k!r} is not an index of a list of {len(node)}")
                node = node[int(k)]
                continue
            if k not in node or node[k] is None:
                node[k] = [] if nxt.isdigit() else {}
            node = node[k]
        last = keys[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(f"--set {path}: {last!r} is not an index of a list of {len(node)}")
            node[int(last)] = value
        else:
            node[last] = value
    return data


def _relative_keys(cls) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("relative_path"))


def _resolve_relative_paths(data: dict, folder: Path) -> None:
    """Relative asset paths (fields marked ``relative_path``) taken from the config's folder, in place;
    ``avatar.template: auto`` is a choice, not a path."""

    def resolve(node, cls) -> None:
        if not isinstance(node, dict):
            return
        for key in _relative_keys(cls):
            value = node.get(key)
            if isinstance(value, str) and not Path(value).is_absolute() and not (key == "template" and value == "auto"):
                node[key] = str((folder / value).resolve())

    resolve(data.get("avatar"), AvatarConfig)
    resolve(data.get("motion"), MotionConfig)
    for entry in data.get("avatars") or []:
        if isinstance(entry, dict):
            resolve(entry.get("avatar"), AvatarConfig)
            resolve(entry.get("motion"), MotionConfig)
    for node in data.get("objects") or []:
        resolve(node, ObjectConfig)


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Load a YAML config (None = ``configs/default.yaml``), apply ``--set`` overrides, validate."""
    path = Path(path) if path is not None else Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    with open(path) as f:
        try:
            data = yaml.safe_load(f) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"config file {path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    apply_overrides(data, overrides or [])
    _resolve_relative_paths(data, path.parent)
    cfg = config_from_dict(data, str(path))
    if cfg.name is None:
        cfg.name = path.stem
    return cfg
