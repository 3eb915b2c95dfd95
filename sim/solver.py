"""The MPM solver: a ``Model`` (static per-particle data), a ``State`` (time-varying data) and a
``Control`` (kinematic targets), all device arrays allocated once and updated in place, and
``MPMSolver.step(state, control, dt)``, a substep that reads top to bottom.

Units: metres, seconds, kilograms, pascals. The substep is

    [kinematic target of the substep] -> clear grids -> P2G (physics grid + kinematic grids)
    -> grid update (ground, walls) -> G2P (F update, plastic return mapping, health check)

and once per frame, before the substeps, the kinematic driver (``sim.kinematics``) recovers each
avatar's bone transforms by Kabsch, applies the target's incremental transform, skins the next
pose and injects the kinematic velocity (renewed per substep with
``kinematic_interpolation="substep"``). G2P records the first particle of the frame with NaN/Inf
or a speed above ``max_speed_mps`` on the device; the record is read once per frame.

With ``SolverOptions.active_region`` (the default on the CPU) the grid work is limited to the nodes particles
occupy: P2G records the bounding box of its particles' stencils on the device (atomic min/max), the
grid update visits only that box and the next substep's clearing zeroes only what was written (no
host synchronisation, so the substeps stay graph-capturable). Particles with Young's modulus 0 get
no stress evaluation, and a scene without rigs gets no driver and a 1-node kinematic grid.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import _kernels as K
from .idle import FramePlan, IdlePlanner
from .kinematics import KinematicDriver, KinematicRig, rig_root_position
from .materials import MATERIALS

__all__ = ["GridSpec", "ParticleSet", "cell_order", "SolverOptions", "Model", "State", "Control", "MPMSolver", "SimulationError",
           "lame_parameters", "servo_conflict", "solver_memory_bytes"]

log = logging.getLogger(__name__)

METHODS = ("decoupled", "basic", "no_stress")
KINEMATIC_INTERPOLATIONS = ("frame", "substep")
#: The keys of a ``SolverOptions.rig_servo`` entry.
SERVO_KEYS = ("settle_time_s", "pose_tracking_gain", "response_damping", "response_time_s")
_INT_MAX = 2**31 - 1
#: On the CPU the grid kernels (clear, update) run as this many slabs of the active box along x, one thread
#: each; fixed, so the contact impulses (summed per slab, then in slab order) do not depend on the cores.
GRID_SLABS = 4
#: Work below which a CPU kernel runs as one launch in the calling thread (a thread's start costs ~0.1 ms):
#: particles per G2P chunk, particles for the two P2G scatters, nodes of the active box for the grid slabs.
#: Sizes only decide where the work runs; the result is the same either way.
MIN_CHUNK_PARTICLES = 8192
MIN_SPLIT_P2G_PARTICLES = 16384
MIN_SLAB_NODES = 65536
#: Threads of the grid launches that stride over the active box sized on the device (CUDA; ``MPMSolver._box_on_device``).
BOX_THREADS = 1 << 18
MIN_BOX_THREADS = 1 << 15  # ... and at least this many (else the particle count rounded up to a power of 2)
#: ``SolverOptions.cuda_block_dim=None``: the particle kernels' blocks shrink until the particles fill this many
#: blocks per multiprocessor (or 32 threads a block).
CUDA_BLOCKS_PER_SM = 4
_pools: dict[int, ThreadPoolExecutor] = {}
_pools_lock = threading.Lock()


def _cpu_workers() -> int:
    """Threads for the CPU chunks: ``$PIAVATAR_SIM_WORKERS`` if set (>= 1), else the usable cores."""
    env = os.environ.get("PIAVATAR_SIM_WORKERS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise ValueError(f"PIAVATAR_SIM_WORKERS must be a positive integer, got {env!r}") from None
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _cpu_pool(workers: int) -> ThreadPoolExecutor:
    """A shared pool of ``workers`` threads."""
    workers = max(1, int(workers))
    with _pools_lock:
        if workers not in _pools:
            _pools[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mpm-chunk")
        return _pools[workers]


def _run_chunks(launches: list, device, workers: int = 1) -> None:
    """Launch ``(kernel, dim, inputs)`` per chunk, each from one of ``workers`` pool threads (Warp releases the
    GIL while a CPU kernel runs), and wait for all; the first error is raised. With one launch or one
    worker they run in this thread, in order (CUDA launches and captures stay on the caller's stream)."""
    if len(launches) == 1 or workers <= 1:
        for kernel, dim, inputs in launches:
            wp.launch(kernel, dim, inputs=inputs, device=device)
        return
    pool = _cpu_pool(min(workers, len(launches)))
    futures = [pool.submit(wp.launch, kernel, dim, inputs=inputs, device=device) for kernel, dim, inputs in launches]
    for f in futures:
        f.result()


def _make_health_view(record, speed, escaped, first_particle: int):
    view = K.structs.Health()
    view.record, view.speed, view.escaped, view.first_particle = record, speed, escaped, int(first_particle)
    return view
_HEALTH_WHAT = {K.transfer.HEALTH_POSITION: "a non-finite position", K.transfer.HEALTH_VELOCITY: "a non-finite velocity",
                K.transfer.HEALTH_DEFORMATION: "a non-finite deformation gradient F"}


def servo_conflict(settle_time_s: float | None, pose_tracking_gain: float = 0.0, response_damping: float = 0.0) -> bool:
    """Whether a servo's time constant [s] and explicit per-frame fractions are both given: the servo sets
    both fractions from ``settle_time_s``, so they must be 0 while it is on (the one rule; ``SolverOptions``
    and the config's validation both ask it)."""
    return settle_time_s is not None and bool(pose_tracking_gain or response_damping)


def solver_memory_bytes(particles: "ParticleSet", grid: "GridSpec", options: "SolverOptions",
                        rigs: "list[KinematicRig] | tuple" = ()) -> int:
    """What ``MPMSolver(particles, grid, options, rigs)`` allocates on its device [bytes], from the sizes
    alone (before anything is allocated): per particle the state and model (184 B), the physics grid
    (16 B per node and contact field), the kinematic grids (16 B per node and avatar, decoupled), the
    idle planner's node flags (1 B per node and body), per driven particle the driver's skinning data,
    and the motion's transforms (64 B per joint and frame). Within a few per cent of what is allocated
    (``tests/sim/test_memory_estimate.py``)."""
    n = len(particles)
    nodes = int(np.prod(grid.shape))
    fields = int(particles.contact_field.max()) + 1 if n else 1
    decoupled = options.method == "decoupled"
    kinematic = len(rigs) if decoupled and rigs else 0
    total = 188 * n + 16 * nodes * fields + (16 * nodes * kinematic if kinematic else 16)
    if options.skip_idle and decoupled and options.exact_kinematics:
        bodies = int(particles.body.max()) + 1 if particles.body is not None and n else len(rigs) + 1
        total += nodes * max(bodies, len(rigs), 1)
    for r in rigs:
        d, k, j = len(r.driven_particles), r.skin_indices.shape[1], r.num_joints
        total += d * (40 + 8 * k) + 20 * len(r.bone_particles) + 64 * j * (r.num_frames + 1 + 10) + 32 * j
    return int(total)


def response_rates(num_particles: int, rigs: "list[KinematicRig] | tuple", options: "SolverOptions") -> np.ndarray:
    """``Model.response_rate``: per particle the decay rate [1/s] of its physical response, shape (P,),
    float32: ``1 / options.response_time(r)`` for rig ``r``'s driven particles at full drive
    (``kinematic_scale`` 1 or unset), 0 for attenuated ones, objects and rigs without one."""
    rates = np.zeros(num_particles, np.float32)
    for r, rig in enumerate(rigs):
        tau = options.response_time(r)
        if tau is None:
            continue
        full = np.ones(len(rig.driven_particles), bool) if rig.kinematic_scale is None else np.asarray(rig.kinematic_scale) >= 1.0
        rates[rig.driven_particles[full]] = 1.0 / tau
    return rates


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Each of the low 16 bits of ``v`` moved to every third bit (the Morton interleave)."""
    v = v.astype(np.uint64) & np.uint64(0xFFFF)
    for shift, mask in ((16, 0x0000FF0000FF), (8, 0x00F00F00F00F), (4, 0x0C30C30C30C3), (2, 0x249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def cell_order(positions: np.ndarray, grid: "GridSpec", body: np.ndarray | None = None) -> np.ndarray:
    """A storage order of particles that follows the grid: by ``body`` (shape (P,), int; each body's rows
    stay one block, in body order), then by the Morton (Z-order) code of the grid cell holding the
    particle, so that consecutive particles touch the same or neighbouring nodes (meant for cache reuse in
    P2G and G2P and for a CUDA warp's atomics to land together; what it pays: ``bench/NOTES.md``, session 12:
    nothing on the CPU). Stable: particles of one cell keep their
    relative order. Returns ``order`` (P,), int64: new row ``i`` holds old particle ``order[i]``."""
    x = np.asarray(positions, np.float64)
    cell = np.floor((x - np.asarray(grid.origin, np.float64)) / grid.dx).astype(np.int64)
    cell = np.clip(cell, 0, np.asarray(grid.shape, np.int64) - 1)
    key = _spread_bits(cell[:, 0]) | (_spread_bits(cell[:, 1]) << np.uint64(1)) | (_spread_bits(cell[:, 2]) << np.uint64(2))
    if body is not None:
        key = key | (np.asarray(body, np.uint64) << np.uint64(48))
    return np.argsort(key, kind="stable")


class SimulationError(RuntimeError):
    """The simulation produced NaN/Inf or left its valid state; the message says where."""


def lame_parameters(youngs_modulus: np.ndarray, poisson_ratio: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lamé parameters ``(mu, lambda)`` [Pa] from Young's modulus [Pa] and Poisson's ratio."""
    E = np.asarray(youngs_modulus, np.float64)
    nu = np.asarray(poisson_ratio, np.float64)
    mu = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return mu.astype(np.float32), lam.astype(np.float32)


@dataclass(frozen=True)
class GridSpec:
    """A dense node grid: node ``(i, j, k)`` at ``origin + dx * (i, j, k)``.

    Attributes:
        origin: World position of node (0, 0, 0) [m], shape (3,).
        dx: Node spacing [m].
        shape: Node counts (nx, ny, nz).
        wall_cells: Boundary layer thickness in cells; particles are kept inside it.
    """

    origin: tuple[float, float, float]
    dx: float
    shape: tuple[int, int, int]
    wall_cells: int = 3

    @staticmethod
    def from_bounds(lower, upper, dx: float, wall_cells: int = 3) -> "GridSpec":
        """The smallest grid whose particle-admissible box contains ``[lower, upper]`` [m]."""
        lower = np.asarray(lower, np.float64)
        upper = np.asarray(upper, np.float64)
        if dx <= 0:
            raise ValueError(f"dx must be > 0, got {dx}")
        if np.any(upper <= lower):
            raise ValueError(f"upper must exceed lower on every axis, got lower={lower}, upper={upper}")
        origin = lower - wall_cells * dx
        shape = np.ceil((upper - origin) / dx).astype(int) + wall_cells + 1
        return GridSpec(tuple(float(o) for o in origin), float(dx), tuple(int(s) for s in shape), wall_cells)

    @property
    def lower(self) -> np.ndarray:
        """Lowest position a particle may take [m] (inside the wall layer)."""
        return np.asarray(self.origin) + self.wall_cells * self.dx

    @property
    def upper(self) -> np.ndarray:
        """Highest position a particle may take [m]."""
        return np.asarray(self.origin) + (np.asarray(self.shape) - 1 - self.wall_cells) * self.dx

    @property
    def num_nodes(self) -> int:
        return int(np.prod(self.shape))


@dataclass
class ParticleSet:
    """Host-side description of every simulated particle (all avatars and objects).

    Attributes:
        positions: Initial positions [m], shape (P, 3), float32.
        velocities: Initial velocities [m/s], shape (P, 3), float32.
        volumes: Rest volumes [m^3], shape (P,), float32.
        densities: Densities [kg/m^3], shape (P,), float32 (mass = density * volume).
        youngs_modulus: Young's modulus [Pa], shape (P,), float32 (0 = no elastic stress).
        poisson_ratio: Poisson's ratio, shape (P,), float32, in [0, 0.5).
        gravity_scale: Multiplier of gravity per particle, shape (P,), float32 (0 = no gravity).
        kinematic_field: Index of the avatar (kinematic grid) driving the particle, -1 for none,
            shape (P,), int32.
        material: Constitutive model code per particle (``sim.materials.MATERIALS``), shape (P,),
            int32; None = fixed corotated for all.
        contact_field: Physics-grid field (body) of the particle, shape (P,), int32, values
            0..B-1; None = 0 for all (one shared, sticky grid). Particles of different fields meet
            through multi-field contact (no tension, free slip or Coulomb friction).
        yield_stress: von Mises yield stress [Pa] (bound on the norm of the deviatoric Kirchhoff
            stress; see ``sim.materials``), shape (P,), float32, >= 0; used by ``von_mises``
            particles only; 0 (and None, the default) = no plasticity.
        labels: Index into ``label_names`` per particle (a body region, an object), shape (P,), int32,
            -1 = unlabelled; None = -1 for all. Error messages name a particle's label.
        label_names: Names of the labels, a tuple of str.
        body: The body (an avatar or an object) each particle belongs to, shape (P,), int32, >= 0:
            the units ``SolverOptions.skip_idle`` simulates or skips as a whole, and their order in
            ``MPMSolver.body_live``; an avatar's should equal its ``kinematic_field``, objects come
            after the avatars. None: a driven particle's ``kinematic_field``, and one body for all
            undriven particles.
    """

    positions: np.ndarray
    velocities: np.ndarray
    volumes: np.ndarray
    densities: np.ndarray
    youngs_modulus: np.ndarray
    poisson_ratio: np.ndarray
    gravity_scale: np.ndarray
    kinematic_field: np.ndarray
    contact_field: np.ndarray | None = None
    material: np.ndarray | None = None
    yield_stress: np.ndarray | None = None
    labels: np.ndarray | None = None
    label_names: tuple[str, ...] = ()
    body: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.positions is None:
            raise ValueError("ParticleSet.positions must be an array of shape (P, 3), got None")
        n = len(self.positions)
        if self.contact_field is None:
            self.contact_field = np.zeros(n, np.int32)
        if self.material is None:
            self.material = np.zeros(n, np.int32)
        if self.yield_stress is None:
            self.yield_stress = np.zeros(n, np.float32)
        if self.labels is None:
            self.labels = np.full(n, -1, np.int32)
        names = () if self.label_names is None else np.asarray(self.label_names).reshape(-1)
        self.label_names = tuple(str(name) for name in names)
        for name, shape in [("positions", (n, 3)), ("velocities", (n, 3)), ("volumes", (n,)), ("densities", (n,)),
                            ("youngs_modulus", (n,)), ("poisson_ratio", (n,)), ("gravity_scale", (n,)),
                            ("kinematic_field", (n,)), ("contact_field", (n,)), ("material", (n,)),
                            ("yield_stress", (n,)), ("labels", (n,))] + ([("body", (n,))] if self.body is not None else []):
            a = getattr(self, name)
            if a is None or a.shape != shape:
                raise ValueError(f"ParticleSet.{name} must have shape {shape}, got {None if a is None else a.shape}")
        if np.any(self.volumes <= 0) or np.any(self.densities <= 0):
            raise ValueError("ParticleSet volumes and densities must be > 0")
        if np.any((self.poisson_ratio < 0) | (self.poisson_ratio >= 0.5)):
            raise ValueError("ParticleSet poisson_ratio must lie in [0, 0.5)")
        if np.any(self.youngs_modulus < 0):
            raise ValueError("ParticleSet youngs_modulus must be >= 0")
        if np.any(self.contact_field < 0):
            raise ValueError("ParticleSet contact_field must be >= 0")
        if self.body is not None and np.any(self.body < 0):
            raise ValueError("ParticleSet body must be >= 0")
        top = max(MATERIALS.values())
        if np.any((self.material < 0) | (self.material > top)):
            raise ValueError(f"ParticleSet material codes must lie in [0, {top}], got {np.unique(self.material)}")
        if np.any(self.yield_stress < 0):
            raise ValueError("ParticleSet yield_stress must be >= 0")
        if np.any((self.labels < -1) | (self.labels >= len(self.label_names))):
            raise ValueError(f"ParticleSet labels must lie in [-1, {len(self.label_names) - 1}] (indices into "
                             f"label_names), got {np.unique(self.labels)}")

    def __len__(self) -> int:
        return len(self.positions)

    def take(self, rows: np.ndarray) -> "ParticleSet":
        """The particles ``rows`` (indices into this set, shape (Q,)), in that order."""
        rows = np.asarray(rows)
        per_particle = {f: getattr(self, f) for f in ParticleSet.__dataclass_fields__ if f != "label_names"}
        return ParticleSet(**{f: None if a is None else a[rows] for f, a in per_particle.items()},
                           label_names=self.label_names)

    def bodies(self, num_rigs: int) -> np.ndarray:
        """``body``, or where it is None its fallback: a driven particle's ``kinematic_field``, and body
        ``num_rigs`` for every undriven one; shape (P,), int32."""
        if self.body is not None:
            return self.body
        return np.where(self.kinematic_field >= 0, self.kinematic_field, num_rigs).astype(np.int32)

    @property
    def masses(self) -> np.ndarray:
        """Particle masses [kg], shape (P,)."""
        return (self.densities * self.volumes).astype(np.float32)

    @staticmethod
    def concatenate(parts: list["ParticleSet"]) -> "ParticleSet":
        """One set holding ``parts`` in order; equal label names are merged; ``body`` is kept only when
        every part has one."""
        names: list[str] = []
        labels = []
        for part in parts:
            remap = []
            for name in part.label_names:
                if name not in names:
                    names.append(name)
                remap.append(names.index(name))
            labels.append(np.array(remap + [-1], np.int32)[part.labels])  # label -1 picks the trailing -1
        arrays = {f: np.concatenate([getattr(p, f) for p in parts]) for f in ParticleSet.__dataclass_fields__
                  if f not in ("labels", "label_names", "body")}
        if all(p.body is not None for p in parts):
            arrays["body"] = np.concatenate([p.body for p in parts]).astype(np.int32)
        return ParticleSet(**arrays, labels=np.concatenate(labels).astype(np.int32), label_names=tuple(names))


@dataclass
class SolverOptions:
    """Options of ``MPMSolver``.

    Attributes:
        method: ``"decoupled"`` (F <- (I + dt grad v)(I + dt grad v_k)^-1 F), ``"basic"``
            (F <- (I + dt grad v) F) or ``"no_stress"`` (driven particles carry no elastic stress: the
            paper's ablation in which the avatar merges with objects).
        transfer: ``"apic"`` (affine momentum in P2G) or ``"pic"`` (for comparison; dissipative).
        frame_dt: Frame duration [s].
        substeps: Substeps per frame, or None to choose them per frame from the CFL condition and
            the elastic wave speed.
        gravity: Gravity [m/s^2], shape (3,).
        cfl: Fraction of a cell a particle may travel per substep (auto substeps).
        wave_safety: Fraction of ``dx / c`` used as the time step, ``c = sqrt((lam + 2 mu) / rho)``.
        max_substeps: Upper bound on automatic substeps per frame.
        ground_y: Height of the ground plane [m]; use -inf for none.
        ground_friction: Coulomb friction coefficient of the ground.
        ground_sticky: Zero the whole velocity on ground contact instead of Coulomb friction.
        pose_recovery_alpha: Blend of the kinematic velocity toward the simulated positions (0..1).
        bone_pose_recovery_alpha: The same blend for bone particles (None = ``pose_recovery_alpha``);
            1 returns them onto their bone's rigid fit every frame.
        pose_tracking_gain: Fraction of the recovered skeleton's deviation from the target pose
            removed per frame (0 = deviations persist, as in the paper).
        ground_on_response: (decoupled) the ground acts on a node's velocity minus the commanded
            velocity of the driven mass there (``K.grid.grid_update``), so commanded contact with the
            ground (a foot landing where its pose puts it) is not resisted; False = the plain
            velocity meets the ground, as the reference implementation.
        response_damping: Fraction of a driven particle's physical response (``v - v_k``: what
            contacts and stress added to the commanded motion) removed at each frame's kinematic
            update, in [0, 1); 0 = responses persist until stress undoes them (the paper).
        settle_time_s: Time constant [s] of a critically damped pose servo on the recovered skeleton:
            ``pose_tracking_gain`` and ``response_damping`` both become ``1 - exp(-frame_dt / tau)``, so
            per frame the deviation from the pose and the response velocity shrink by the same factor
            (a repeated root: critical damping, no overshoot); a deviation an impact left decays as
            ``exp(-t / tau)`` once the response has been damped. None: the two fractions as given.
        response_time_s: Time constant [s] with which a driven particle's physical response ``v - v_k``
            (and its affine part ``C - C_k``) decays in every substep's G2P, by ``exp(-dt / tau)``: the
            drive's stiffness on a contact's own time scale (a few ms), which the once-per-frame servo
            above cannot give. A limb that is hit deflects by about ``J tau / m`` (impulse ``J``, limb
            mass ``m``; a soft object bounds ``J`` by its own stiffness) instead of being carried off
            within the first frame; the removed momentum goes to the drive, as with the servo.
            Attenuated particles (``KinematicRig.kinematic_scale < 1``: a soft belly, garments) keep
            their free response. Only with the decoupled method and exact kinematics (the response is
            ``v - v_k``); other methods run without it (logged), so one config compares methods. None:
            off (the paper).
        rig_servo: Per-rig overrides of the four options above, a stiff drive for one avatar and a
            compliant one for another: entry ``i`` (a mapping of any of ``settle_time_s``,
            ``pose_tracking_gain``, ``response_damping``, ``response_time_s``) applies to rig ``i``; a missing key, or a rig
            past the end, keeps the value above. Its own ``settle_time_s`` replaces the two fractions for
            that rig; ``{"settle_time_s": None}`` turns the rig's servo off (the fractions above, 0 and 0
            with a servo on: the paper's free response). ``servo_gains(i)`` resolves rig ``i``'s gains.
        max_bone_deviation_deg: Largest rotation [deg] by which a recovered bone may differ from the
            rotation commanded for the frame just simulated (0 = unlimited).
        contact_friction: Coulomb friction coefficient between bodies of different contact fields.
        exact_kinematics: (decoupled only) a driven particle moves with its own commanded velocity
            plus the physical response (physics grid minus kinematic grid) instead of the
            grid-smoothed total; False reproduces the reference implementation's G2P.
        kinematic_interpolation: ``"frame"`` (the reference: one kinematic velocity per frame, the
            chord from the frame's start pose to its end pose) or ``"substep"`` (before every
            substep each joint's transform is interpolated between the frame's start and end, its
            rotation slerped about the joint's pivot (``KinematicRig.heads``, else the skin-weighted
            centroid of its particles) and the pivot moved linearly, and ``v_k`` is the LBS
            displacement over that substep divided by ``dt``: limbs follow arcs within a frame; the
            pose-recovery part of ``v_k`` is held over the frame). Both reach the same pose at the
            frame's end; two small launches more per substep, no host synchronisation.
        max_speed_mps: Largest particle speed [m/s] allowed; a faster particle (or a non-finite x,
            v or F) stops the run with ``SimulationError`` naming the frame, substep, particle and
            its label. Checked on the device in every substep's G2P and read once per frame.
            ``math.inf`` disables the speed bound.
        active_region: Limit the grid work to the nodes particles occupy, field by field: the bounding box of
            each grid field's particles' stencils (base node + 0..2 per axis) is found every substep by P2G
            (on CUDA reduced per thread block, ``K.region.fold_block_boxes``), the grid update (contact,
            ground, walls) visits only the physics fields' boxes, reading each field inside its own box, and
            the next clearing zeroes each field inside its box only. Results equal the whole-grid version
            (False: every node is cleared and updated every substep). On the CPU the grid launches are sized
            to the boxes on the host; on CUDA they are fixed launches striding over the boxes as they are on
            the device (``K.grid.grid_update_box``), so a CUDA graph replays them whatever the boxes. None
            (default): on; measured 1.56x per substep on the CPU, 1.36x (AG scale) and 1.26x (default scene)
            on an H200 (``bench/NOTES.md``).
        kinematic_gradient: (decoupled) where ``grad v_k`` comes from: ``"grid"`` (the method: ``v_k`` scattered
            to the kinematic grid with the physics grid's weights and its gradient gathered back) or
            ``"analytic"`` (an ablation: no kinematic grid; the driver writes each driven particle's
            ``(sum_k w_k R_k - I) / frame_dt`` from its bones' transforms over the frame, ``R_k`` their
            rotations, the weights' own gradient left out, carried along the frame's chord as the
            particles move (``A (I + t A)^-1``); P2G scatters to the physics grid only, ``exact_kinematics``
            measures the response against the particle's own ``v_k`` and the ground meets the plain velocity).
            Needs ``kinematic_interpolation="frame"``. Cheaper P2G, a less consistent gradient
            (``bench/NOTES.md``).
        skip_idle: Simulate per frame only the bodies that need it (``sim.idle``): an avatar that is
            alone, settled and not stopped by the ground moves by LBS alone, an object at rest with
            nothing near sleeps, a frame with nothing to simulate runs no substep. Needs the decoupled
            method with exact kinematics (otherwise every body is simulated every frame). False: every
            body, every frame (the reference).
        skip_idle_tolerance_m: Largest deviation [m] from its LBS target of an avatar that is skipped
            (its seam when skipping starts), and the motion over ``sim.idle.SLEEP_FRAMES`` frames of an
            object allowed to sleep.
        cuda_block_dim: Threads per block of the particle kernels (P2G, G2P) on CUDA. None (default): 256, halved
            (down to 32) while the particles would fill fewer than ``CUDA_BLOCKS_PER_SM`` blocks per
            multiprocessor, so a small scene's P2G spreads its atomics over every SM. Results do not depend on
            it. Ignored on the CPU.
        shared_scatter: (CUDA, with ``active_region``) P2G sums each thread block's particles in shared memory
            first where they feed one field and fit a window of ``K.transfer.window_capacity()`` nodes, then adds each
            node to the grids once (``K.transfer.scatter_window``); other blocks scatter particle by particle.
            It is meant for particles stored in grid order (``cell_order``; ``benchmark.py --particle-order
            cell``), where a block's particles span a few hundred nodes. Off by default until it is timed on a
            GPU (``bench/NOTES.md``, session 16). Results equal the particle-by-particle scatter's up to float
            summation order. The CPU scatters particle by particle.
        cpu_threads: Threads of the CPU kernels (Warp's CPU kernels run on one core each): P2G's physics
            and kinematic scatters run as two launches, G2P (a gather: each particle reads the grid and
            writes only itself) as this many chunks of the particles, the grid clear and update as
            ``GRID_SLABS`` slabs of the active box, each launched from a thread of its own. Results do not
            depend on it. None (default): the usable cores (``$PIAVATAR_SIM_WORKERS`` if set); 1: every
            launch in the calling thread. Work too small to pay for a thread (``MIN_CHUNK_PARTICLES``,
            ``MIN_SPLIT_P2G_PARTICLES``, ``MIN_SLAB_NODES``) runs as one launch. Ignored on CUDA.
    """

    method: str = "decoupled"
    transfer: str = "apic"
    frame_dt: float = 1.0 / 30.0
    substeps: int | None = None
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)
    cfl: float = 0.5
    wave_safety: float = 0.4
    max_substeps: int = 2000
    ground_y: float = 0.0
    ground_friction: float = 0.5
    ground_sticky: bool = False
    pose_recovery_alpha: float = 0.0
    bone_pose_recovery_alpha: float | None = None
    pose_tracking_gain: float = 0.0
    response_damping: float = 0.0
    settle_time_s: float | None = None
    response_time_s: float | None = None
    rig_servo: tuple[dict, ...] = ()
    ground_on_response: bool = True
    max_bone_deviation_deg: float = 10.0
    contact_friction: float = 0.0
    exact_kinematics: bool = True
    kinematic_interpolation: str = "frame"
    max_speed_mps: float = 100.0
    active_region: bool | None = None
    kinematic_gradient: str = "grid"
    skip_idle: bool = False
    skip_idle_tolerance_m: float = 1.0e-3
    cuda_block_dim: int | None = None
    shared_scatter: bool = False
    cpu_threads: int | None = None

    def __post_init__(self) -> None:
        if self.cuda_block_dim is not None and int(self.cuda_block_dim) not in (32, 64, 128, 256, 512, 1024):
            raise ValueError(f"cuda_block_dim must be None (auto) or one of 32, 64, 128, 256, 512, 1024, "
                             f"got {self.cuda_block_dim!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.kinematic_interpolation not in KINEMATIC_INTERPOLATIONS:
            raise ValueError(f"kinematic_interpolation must be one of {KINEMATIC_INTERPOLATIONS}, "
                             f"got {self.kinematic_interpolation!r}")
        if self.kinematic_gradient not in ("grid", "analytic"):
            raise ValueError(f"kinematic_gradient must be 'grid' or 'analytic', got {self.kinematic_gradient!r}")
        if self.kinematic_gradient == "analytic" and self.kinematic_interpolation != "frame":
            raise ValueError("kinematic_gradient='analytic' needs kinematic_interpolation='frame' (its gradient is the "
                             f"frame's chord), got kinematic_interpolation={self.kinematic_interpolation!r}")
        if not self.max_speed_mps > 0:
            raise ValueError(f"max_speed_mps must be > 0 (math.inf for no bound), got {self.max_speed_mps}")
        if self.transfer not in ("apic", "pic"):
            raise ValueError(f"transfer must be 'apic' or 'pic', got {self.transfer!r}")
        if not self.frame_dt > 0:
            raise ValueError(f"frame_dt must be > 0, got {self.frame_dt}")
        if self.substeps is not None and int(self.substeps) < 1:
            raise ValueError(f"substeps must be >= 1 or None (auto), got {self.substeps}")
        if not self.skip_idle_tolerance_m > 0:
            raise ValueError(f"skip_idle_tolerance_m must be > 0, got {self.skip_idle_tolerance_m}")
        if self.cpu_threads is not None and not (isinstance(self.cpu_threads, (int, np.integer)) and 1 <= self.cpu_threads <= 64):
            raise ValueError(f"cpu_threads must be None or an integer in [1, 64], got {self.cpu_threads!r}")
        if not 0.0 <= self.pose_recovery_alpha <= 1.0:
            raise ValueError(f"pose_recovery_alpha must lie in [0, 1], got {self.pose_recovery_alpha}")
        if self.settle_time_s is not None and not self.settle_time_s > 0:
            raise ValueError(f"settle_time_s must be > 0 (or None), got {self.settle_time_s}")
        if servo_conflict(self.settle_time_s, self.pose_tracking_gain, self.response_damping):
            raise ValueError("give either settle_time_s or pose_tracking_gain / response_damping, not both "
                             f"(got settle_time_s={self.settle_time_s}, pose_tracking_gain={self.pose_tracking_gain}, "
                             f"response_damping={self.response_damping})")
        if self.response_time_s is not None and not self.response_time_s > 0:
            raise ValueError(f"response_time_s must be > 0 (or None), got {self.response_time_s}")
        self.rig_servo = tuple(dict(o) for o in self.rig_servo)
        for i, o in enumerate(self.rig_servo):
            self._check_rig_servo(f"rig_servo[{i}]", o)

    def _check_rig_servo(self, key: str, o: dict) -> None:
        unknown = sorted(set(o) - set(SERVO_KEYS))
        if unknown:
            raise ValueError(f"{key}: unknown keys {unknown}; allowed: {', '.join(SERVO_KEYS)}")
        tau = o.get("settle_time_s", self.settle_time_s)
        if "settle_time_s" in o and tau is not None and not tau > 0:
            raise ValueError(f"{key}.settle_time_s must be > 0 (or None), got {tau}")
        if o.get("response_time_s") is not None and not o["response_time_s"] > 0:
            raise ValueError(f"{key}.response_time_s must be > 0 (or None), got {o['response_time_s']}")
        if not 0.0 <= o.get("pose_tracking_gain", 0.0) <= 1.0:
            raise ValueError(f"{key}.pose_tracking_gain must lie in [0, 1], got {o['pose_tracking_gain']}")
        if not 0.0 <= o.get("response_damping", 0.0) < 1.0:
            raise ValueError(f"{key}.response_damping must lie in [0, 1), got {o['response_damping']}")
        if servo_conflict(tau, o.get("pose_tracking_gain", 0.0), o.get("response_damping", 0.0)):
            raise ValueError(f"{key}: give either settle_time_s or pose_tracking_gain / response_damping, not both "
                             f"(settle_time_s={tau}, pose_tracking_gain={o.get('pose_tracking_gain')}, "
                             f"response_damping={o.get('response_damping')}); settle_time_s None turns the servo off")

    def servo_gains(self, rig: int | None = None) -> tuple[float, float]:
        """``(pose_tracking_gain, response_damping)`` per frame, from ``settle_time_s`` when it is set; of
        rig ``rig`` with its ``rig_servo`` override (None: the options' own, as for a rig without one)."""
        o = self._rig_override(rig)
        tau = o.get("settle_time_s", self.settle_time_s)
        if tau is None:
            return o.get("pose_tracking_gain", self.pose_tracking_gain), o.get("response_damping", self.response_damping)
        rate = 1.0 - math.exp(-self.frame_dt / tau)
        return rate, rate

    def response_time(self, rig: int | None = None) -> float | None:
        """``response_time_s`` of rig ``rig`` (its ``rig_servo`` override, else the options' own)."""
        return self._rig_override(rig).get("response_time_s", self.response_time_s)

    def _rig_override(self, rig: int | None) -> dict:
        """Rig ``rig``'s ``rig_servo`` entry ({} for None, or a rig past the end)."""
        return self.rig_servo[rig] if rig is not None and rig < len(self.rig_servo) else {}


class _DeviceView:
    """``device_view()``: the fields named in ``_view_fields`` as one ``_view_struct`` (a ``wp.struct`` the
    kernels take), cached and rebuilt after any field is reassigned (arrays are updated in place, so a
    captured CUDA graph keeps pointing at them)."""

    _view_struct = None
    _view_fields: tuple[str, ...] = ()
    _per_body_fields: tuple[str, ...] = ()  # view fields indexed by body, not by particle (not sliced)

    def __setattr__(self, name, value) -> None:
        object.__setattr__(self, name, value)
        if name not in ("_view", "_chunk_views"):
            object.__setattr__(self, "_view", None)
            object.__setattr__(self, "_chunk_views", None)

    def chunk_views(self, chunks: tuple[tuple[int, int], ...]) -> list:
        """``device_view()`` of each particle range ``[lo, hi)`` of ``chunks``: its per-particle arrays
        sliced (views, no copies), cached like ``device_view``."""
        cached = getattr(self, "_chunk_views", None)
        if cached is None or cached[0] != chunks:
            views = []
            for lo, hi in chunks:
                view = self._view_struct()
                for name in self._view_fields:
                    array = getattr(self, name)
                    setattr(view, name, array if name in self._per_body_fields else array[lo:hi])
                views.append(view)
            cached = (chunks, views)
            object.__setattr__(self, "_chunk_views", cached)
        return cached[1]

    def device_view(self):
        if getattr(self, "_view", None) is None:
            view = self._view_struct()
            for name in self._view_fields:
                setattr(view, name, getattr(self, name))
            object.__setattr__(self, "_view", view)
        return self._view


@dataclass
class Model(_DeviceView):
    """Static per-particle data on the device, set when the solver is built (P particles, K kinematic
    grids). Arrays are allocated once (``MPMSolver.without_kinematic_grids`` swaps ``kinematic_field``
    for the duration of a block).

    Attributes:
        mass: Particle masses [kg], shape (P,), float32.
        volume: Rest volumes [m^3], shape (P,), float32.
        mu: First Lamé parameter [Pa], shape (P,), float32 (0 for driven particles with ``no_stress``).
        lam: Second Lamé parameter [Pa], shape (P,), float32.
        gravity_scale: Multiplier of gravity, shape (P,), float32.
        material: Constitutive model code (``sim.materials.MATERIALS``), shape (P,), int32.
        yield_stress: von Mises yield stress [Pa], shape (P,), float32.
        contact_field: Physics-grid field (body) of each particle, shape (P,), int32, in [0, B).
        kinematic_field: Kinematic grid each particle feeds, shape (P,), int32, -1 for none (all -1
            unless the method is ``decoupled``).
        kinematic_body: Physics-grid body of each kinematic grid's particles, shape (max(K, 1),), int32.
        body: The avatar or object each particle belongs to (``ParticleSet.body``), shape (P,), int32.
        response_rate: Decay rate [1/s] of a driven particle's physical response in G2P
            (``1 / SolverOptions.response_time(rig)``), shape (P,), float32; 0 = none.
        labels: Label index per particle (host copy, for error messages), shape (P,), int32, -1 = none.
        label_names: Names of the labels.
    """

    mass: wp.array
    volume: wp.array
    mu: wp.array
    lam: wp.array
    gravity_scale: wp.array
    material: wp.array
    yield_stress: wp.array
    contact_field: wp.array
    kinematic_field: wp.array
    kinematic_body: wp.array
    body: wp.array
    response_rate: wp.array
    labels: np.ndarray
    label_names: tuple[str, ...]

    _view_struct = K.structs.ParticleModel
    _view_fields = ("mass", "volume", "mu", "lam", "gravity_scale", "material", "yield_stress", "contact_field",
                    "kinematic_field", "body", "response_rate")



@dataclass
class State(_DeviceView):
    """Time-varying data on the device, updated in place (so a captured CUDA graph stays valid).

    Attributes:
        x: Positions [m], shape (P,), wp.vec3.
        v: Velocities [m/s], shape (P,), wp.vec3.
        C: Affine velocities [1/s], shape (P,), wp.mat33.
        F: Deformation gradients, shape (P,), wp.mat33 (with ``decoupled``: the elastic part only).
        kinematic_velocity: Commanded velocities [m/s], shape (P,), wp.vec3 (0 for undriven particles).
        kinematic_C: Commanded affine velocities [1/s], shape (P,), wp.mat33.
        body_live: Per body, 1 if it is simulated in the current frame (``SolverOptions.skip_idle``),
            shape (B,), int32 (all 1 without it).
        bone_transforms: Bone transforms recovered at the start of the latest frame, world from
            canonical, shape (J_total,), wp.mat44 (all rigs' joints concatenated); None without rigs.
    """

    x: wp.array
    v: wp.array
    C: wp.array
    F: wp.array
    kinematic_velocity: wp.array
    kinematic_C: wp.array
    body_live: wp.array
    bone_transforms: wp.array | None = None

    _view_struct = K.structs.ParticleState
    _view_fields = ("x", "v", "C", "F", "kinematic_velocity", "kinematic_C", "body_live")
    _per_body_fields = ("body_live",)



MPMState = State  # the name of earlier versions


@dataclass
class Control:
    """Kinematic targets on the device (None without rigs): the motion, and what ``begin_frame``
    derives from it for the frame being simulated (updated in place).

    Attributes:
        targets: Target skinning transforms per motion frame, shape (T + 1, J_total), wp.mat44.
        bone_targets: The transforms each joint is driven toward by the frame's end, shape
            (J_total,), wp.mat44.
        recovery_velocity: Pose-recovery part of each driven particle's commanded velocity [m/s],
            held over the frame, shape (D,), wp.vec3.
    """

    targets: wp.array | None = None
    bone_targets: wp.array | None = None
    recovery_velocity: wp.array | None = None


@dataclass
class SolverTiming:
    substeps: int = 0
    frames: int = 0
    substep_s: float = 0.0
    kinematic_s: float = 0.0
    dt_history: list = field(default_factory=list)


def _model_array(name: str) -> property:
    """``MPMSolver.<name>``: the solver's ``model.<name>`` (read and write)."""
    def get(self):
        return getattr(self.model, name)

    def put(self, value) -> None:
        setattr(self.model, name, value)

    return property(get, put, doc=f"``model.{name}`` (see ``Model``).")


class MPMSolver:
    """Explicit MLS-MPM (APIC, quadratic B-splines, per-particle materials incl. von Mises plasticity)
    with decoupled kinematic driving.

    Args:
        particles: All particles of the scene.
        grid: The background grid; every particle must start inside ``[grid.lower, grid.upper]``.
        options: See ``SolverOptions``.
        rigs: One ``KinematicRig`` per driven avatar; rig ``a`` drives the particles whose
            ``kinematic_field == a``.
        device: Warp device; None picks Warp's preferred device.
    """

    mass = _model_array("mass")
    volume = _model_array("volume")
    mu = _model_array("mu")
    lam = _model_array("lam")
    gravity_scale = _model_array("gravity_scale")
    material = _model_array("material")
    yield_stress = _model_array("yield_stress")
    contact_field = _model_array("contact_field")
    kinematic_field = _model_array("kinematic_field")
    kinematic_body = _model_array("kinematic_body")
    labels = _model_array("labels")
    label_names = _model_array("label_names")

    def __init__(self, particles: ParticleSet, grid: GridSpec, options: SolverOptions,
                 rigs: list[KinematicRig] | None = None, device=None) -> None:
        self.device = wp.get_device(device)
        self.grid = grid
        self.options = options
        self.num_particles = len(particles)
        rigs = list(rigs or [])
        if len(options.rig_servo) > len(rigs):
            raise ValueError(f"rig_servo must have at most one entry per rig ({len(rigs)}), got {len(options.rig_servo)}")
        self._rigs = rigs
        lo, hi = grid.lower, grid.upper
        outside = np.any((particles.positions < lo) | (particles.positions > hi), axis=1)
        if outside.any():
            i = int(np.argmax(outside))
            raise ValueError(f"particle {i} at {particles.positions[i]} lies outside the grid's box [{lo}, {hi}]")
        if self.num_particles >= _INT_MAX // K.transfer.HEALTH_CODES:  # the health record keys particle * codes in int32
            raise ValueError(f"at most {_INT_MAX // K.transfer.HEALTH_CODES - 1} particles are supported, "
                             f"got {self.num_particles}")
        fields = particles.kinematic_field
        if np.any(fields >= len(rigs)) or np.any(fields < -1):
            raise ValueError(f"kinematic_field values must lie in [-1, {len(rigs) - 1}] (one per rig), got {np.unique(fields)}")

        mu, lam = lame_parameters(particles.youngs_modulus, particles.poisson_ratio)
        if options.method == "no_stress":
            mu[fields >= 0] = 0.0
            lam[fields >= 0] = 0.0
        masses = particles.masses
        stiff = (mu > 0) | (lam > 0)
        rho = particles.densities
        self.wave_speed = float(np.sqrt(((lam + 2 * mu)[stiff] / rho[stiff]).max())) if stiff.any() else 0.0
        body = particles.bodies(len(rigs))
        if particles.body is not None and np.any(body[fields >= 0] != fields[fields >= 0]):
            raise ValueError("ParticleSet.body of a driven particle must equal its kinematic_field (its rig's index)")
        #: Bodies (avatars, then objects; ``ParticleSet.body``): the units ``skip_idle`` simulates or skips.
        self.body_count = max(int(body.max()) + 1 if len(body) else 1, len(rigs), 1)
        wave2 = np.zeros(self.body_count)
        np.maximum.at(wave2, body[stiff], ((lam + 2 * mu) / rho)[stiff])
        #: Elastic wave speed [m/s] of each body's stiffest particle, shape (body_count,).
        self.body_wave_speed = np.sqrt(wave2)

        dev = self.device
        n = self.num_particles
        identity = np.tile(np.eye(3, dtype=np.float32), (n, 1, 1))
        #: Time-varying data (``State``), updated in place.
        self.state = State(
            x=wp.array(particles.positions, dtype=wp.vec3, device=dev),
            v=wp.array(particles.velocities, dtype=wp.vec3, device=dev),
            C=wp.zeros(n, dtype=wp.mat33, device=dev),
            F=wp.array(identity, dtype=wp.mat33, device=dev),
            kinematic_velocity=wp.zeros(n, dtype=wp.vec3, device=dev),
            kinematic_C=wp.zeros(n, dtype=wp.mat33, device=dev),
            body_live=wp.ones(self.body_count, dtype=int, device=dev),
        )
        decoupled = options.method == "decoupled"
        self.num_fields = len(rigs) if decoupled else 0
        grid_field = fields if decoupled else np.full(n, -1, np.int32)

        shape = grid.shape
        self.num_bodies = int(particles.contact_field.max()) + 1 if n else 1
        #: The physics grid, shape (B, *grid), vec4: momentum [kg m/s] (velocity [m/s] after the grid update) in
        #: xyz, mass [kg] in w (``K.structs.Grids``; ``grid_numpy`` splits it).
        self.grid_node = wp.zeros((self.num_bodies, *shape), dtype=wp.vec4, device=dev)
        #: Momentum [N s] each physics field has received through multi-field contact since the last
        #: ``take_contact_impulses``, shape (B,), vec3 (``K.grid.grid_update``).
        self.contact_impulse = wp.zeros(self.num_bodies, dtype=wp.vec3, device=dev)
        # The physics-grid body that each kinematic field's particles belong to (for the ground).
        kinematic_body = np.full(max(self.num_fields, 1), -1, np.int32)
        for g in range(self.num_fields):
            bodies, counts = np.unique(particles.contact_field[fields == g], return_counts=True)
            if len(bodies):
                kinematic_body[g] = bodies[np.argmax(counts)]
            if len(bodies) > 1:
                log.warning("kinematic field %d spans contact fields %s; the ground's commanded velocity uses field %d",
                            g, bodies.tolist(), kinematic_body[g])
        #: Static per-particle data (``Model``).
        self.model = Model(
            mass=wp.array(masses, dtype=float, device=dev),
            volume=wp.array(particles.volumes, dtype=float, device=dev),
            mu=wp.array(mu, dtype=float, device=dev),
            lam=wp.array(lam, dtype=float, device=dev),
            gravity_scale=wp.array(particles.gravity_scale, dtype=float, device=dev),
            material=wp.array(particles.material.astype(np.int32), dtype=int, device=dev),
            yield_stress=wp.array(particles.yield_stress.astype(np.float32), dtype=float, device=dev),
            contact_field=wp.array(particles.contact_field.astype(np.int32), dtype=int, device=dev),
            kinematic_field=wp.array(grid_field.astype(np.int32), dtype=int, device=dev),
            kinematic_body=wp.array(kinematic_body, dtype=int, device=dev),
            body=wp.array(body.astype(np.int32), dtype=int, device=dev),
            response_rate=wp.array(response_rates(n, rigs, options) if decoupled and options.exact_kinematics
                                   else np.zeros(n, np.float32), dtype=float, device=dev),
            labels=particles.labels.copy(),
            label_names=particles.label_names,
        )
        kshape = (self.num_fields, *shape) if self.num_fields else (1, 1, 1, 1)
        # Where kinematic field g holds exactly the particles of contact field g (multi-field contact: an
        # avatar's field is the avatar), its mass is that field's physics mass, scattered by the same
        # particles in the same order: the kinematic nodes' w then stays 0 and the grid update reads the
        # physics node's mass, summed once.
        self.kinematic_mass_shared = self._kinematic_mass_is_physics_mass(grid_field, particles.contact_field,
                                                                          self.num_fields)
        #: The kinematic grids, shape (G, *grid) (G = 0: one unused node), vec4: commanded momentum, then
        #: velocity, in xyz; mass in w, 0 with ``kinematic_mass_shared``.
        self.kinematic_node = wp.zeros(kshape, dtype=wp.vec4, device=dev)

        # Active grid region (K.region): a node box per grid field, row f for physics field f, row B + g for
        # kinematic field g. They start empty (the grids are zero); without active_region every row stays the
        # whole grid and the grids are cleared whole.
        self._active_region = True if options.active_region is None else bool(options.active_region)
        empty = np.array([K.region.REGION_EMPTY_LO] * 3 + [K.region.REGION_EMPTY_HI] * 3, np.int32)
        whole = np.array([0, 0, 0, *(np.asarray(shape) - 1)], np.int32)
        rows = np.tile(empty if self._active_region else whole, (self.num_bodies + self.num_fields, 1))
        # Two buffers: the clear reads the boxes of the latest P2G from one while the next P2G folds its own into
        # the other, so emptying that one costs no launch of its own on CUDA (``clear_grids``). ``region`` is the
        # one of the latest P2G (``_region_index``); every frame's substeps start and end with buffer 0.
        self._regions = (wp.array(rows, dtype=int, device=dev), wp.array(rows, dtype=int, device=dev))
        self._region_index = 0
        # On the CPU launches run synchronously in this thread, so the box is read from host memory
        # (a view, no copy) to size the grid launches; on CUDA they cover the whole grid (threads
        # outside the box return at once) and the box is never read back.
        self._region_hosts = tuple(r.numpy() for r in self._regions) if dev.is_cpu else None
        # Threads of a box-strided grid launch: at most about one wave of an H100 (132 SMs x 2048; a box of half a
        # million nodes is then two nodes a thread), fewer for fewer particles (their boxes are smaller, and a wave
        # of idle threads still costs a small scene's launch its start).
        self._box_threads = int(min(BOX_THREADS, self.grid.num_nodes,
                                    max(MIN_BOX_THREADS, 1 << max(self.num_particles - 1, 0).bit_length())))
        self._particle_block_dim = self._cuda_block_dim(options.cuda_block_dim)
        #: P2G's shared-memory window per thread block (``SolverOptions.shared_scatter``): where the boxes come from
        #: P2G's block reductions (CUDA, or tests emulating it on the CPU).
        self._shared_scatter = bool(options.shared_scatter)

        self.escaped = wp.zeros(1, dtype=int, device=dev)
        self._speed = wp.zeros(1, dtype=float, device=dev)
        self._first_bad = wp.zeros(1, dtype=int, device=dev)
        # The first bad particle of the frame (see K.transfer.report_bad): [substep, particle * codes + code].
        self._health = wp.full(2, _INT_MAX, dtype=int, device=dev)
        self._health_speed = wp.zeros(1, dtype=float, device=dev)
        gains = [options.servo_gains(i) for i in range(len(rigs))]  # (tracking gain, response damping) per rig
        self._analytic_kinematics = options.kinematic_gradient == "analytic" and options.method == "decoupled"
        self.driver = KinematicDriver(rigs, options.frame_dt, options.pose_recovery_alpha, dev,
                                      options.max_bone_deviation_deg, options.bone_pose_recovery_alpha,
                                      [g for g, _ in gains], [b for _, b in gains],
                                      analytic_gradient=self._analytic_kinematics) if rigs else None
        #: Kinematic targets (``Control``); the driver's buffers, shared with ``state.bone_transforms``.
        self.control = Control()
        if self.driver is not None:
            self.state.bone_transforms = self.driver.current
            self.control = Control(self.driver.targets, self.driver.following, self.driver.recovery_velocity)
        self._interpolate = self.driver is not None and options.kinematic_interpolation == "substep"
        #: Per-frame choice of the bodies to simulate (``SolverOptions.skip_idle``); None: all, always.
        self.idle: IdlePlanner | None = None
        if options.skip_idle and decoupled and options.exact_kinematics:
            always = np.zeros(self.body_count, bool)
            for r, rig in enumerate(rigs):  # a weakened drive or its own gravity keeps an avatar moving off its pose
                soft = rig.kinematic_scale is not None and bool(np.any(np.asarray(rig.kinematic_scale) < 1.0))
                always[r] = soft or bool(np.any(particles.gravity_scale[body == r] != 0)) or not options.ground_on_response
            self.idle = IdlePlanner(body, len(rigs), always, self.driver, [len(r.driven_particles) for r in rigs],
                                    grid.origin, grid.shape, grid.dx, options.frame_dt, options.gravity,
                                    options.ground_y, options.skip_idle_tolerance_m, dev, grid.wall_cells,
                                    options.max_speed_mps)
        elif options.skip_idle:
            log.info("skip_idle: every body is simulated every frame (it needs the decoupled method with exact kinematics)")
        if rigs and not (decoupled and options.exact_kinematics) and any(
                options.response_time(r) is not None for r in range(len(rigs))):
            log.info("response_time_s: off (it needs the decoupled method with exact kinematics)")
        self.timing = SolverTiming()
        #: Capture each frame's substeps as a CUDA graph (CUDA only; ignored on CPU).
        self.use_cuda_graphs = True
        self._graphs: dict[int, object] = {}
        self.frame = 0
        self._no_fields = None  # kinematic_field of -1 everywhere (``without_kinematic_grids``), made when needed
        self._stress_norm = None  # ``stress_norms``' output, made when first asked for
        self._origin = wp.vec3(*grid.origin)
        self._lower = wp.vec3(*lo.astype(np.float32))
        self._upper = wp.vec3(*hi.astype(np.float32))
        self._gravity = wp.vec3(*options.gravity)
        self._grids = K.structs.Grids()
        for name, value in (("origin", self._origin), ("dx", float(grid.dx)), ("inv_dx", 1.0 / grid.dx),
                            ("lower", self._lower), ("upper", self._upper), ("node", self.grid_node),
                            ("kinematic_node", self.kinematic_node), ("kinematic_body", self.model.kinematic_body),
                            ("contact_impulse", self.contact_impulse)):
            setattr(self._grids, name, value)
        o = options
        self._params = K.structs.StepParams()
        for name, value in (("apic", int(o.transfer == "apic")), ("decoupled", int(o.method == "decoupled")),
                            ("exact_kinematics", int(o.exact_kinematics)), ("gravity", self._gravity),
                            ("ground_y", float(o.ground_y)), ("ground_friction", float(o.ground_friction)),
                            ("ground_mode", K.grid.BOUNDARY_STICKY if o.ground_sticky else K.grid.BOUNDARY_SLIP),
                            ("ground_on_response", int(o.ground_on_response)), ("wall_cells", int(grid.wall_cells)),
                            ("contact_friction", float(o.contact_friction)),
                            ("max_speed", float(min(o.max_speed_mps, 3.0e38))),
                            ("kinematic_mass_shared", int(self.kinematic_mass_shared)),
                            ("analytic_kinematics", int(self._analytic_kinematics))):
            setattr(self._params, name, value)
        self._health_view = _make_health_view(self._health, self._health_speed, self.escaped, 0)
        self._setup_cpu_chunks(options.cpu_threads)
        log.info("MPM: %d particles, grid %s at dx=%.4f m, %d contact field(s), %d kinematic field(s), method %s, "
                 "wave speed %.2f m/s", n, shape, grid.dx, self.num_bodies, self.num_fields, options.method,
                 self.wave_speed)

    # ---------------------------------------------------------------- one substep
    def step(self, state: State, control: Control, dt: float, index: int = 0, count: int = 1) -> None:
        """Advance ``state`` (in place) by ``dt`` [s] toward ``control``'s targets: substep ``index`` of
        ``count`` in the frame (the index selects the kinematic target with
        ``kinematic_interpolation="substep"`` and names the substep in errors). No host
        synchronisation, so a sequence of steps is graph-capturable."""
        if self._interpolate:
            self.driver.substep_velocity(state, index, count, dt, control)
        self.clear_grids()
        self.particles_to_grid(dt, state)
        self.update_grid()
        self.grid_to_particles(dt, index, state)

    def substep(self, dt: float, index: int = 0, count: int = 1) -> None:
        """``step(self.state, self.control, dt, index, count)``."""
        self.step(self.state, self.control, dt, index, count)

    def clear_grids(self) -> None:
        """Zero the grids before P2G: with ``active_region`` only the nodes the latest P2G wrote (each field
        inside its box ``region``), else every node. The boxes then move to the other buffer, emptied here for
        the coming P2G to fold its boxes into (on CUDA by the clear itself)."""
        if not self._active_region:
            self.grid_node.zero_()
            if self._grid_fields:
                self.kinematic_node.zero_()
            return
        latest, following = self.region, self._regions[1 - self._region_index]
        grids = (self.grid_node, self.kinematic_node)
        if self._box_on_device:
            wp.launch(K.region.clear_region_box, self._box_threads, inputs=[latest, self._grid_fields, self._box_threads,
                                                                           *grids, following], device=self.device)
        else:
            _run_chunks([(K.region.clear_region, dim, [latest, offset, self._grid_fields, *grids])
                         for dim, offset in self._grid_slabs(range(self.num_bodies + self._grid_fields))],
                        self.device, self._workers)
            wp.launch(K.region.region_reset, following.shape[0], inputs=[following, 0], device=self.device)
        self._region_index = 1 - self._region_index

    @property
    def region(self) -> wp.array:
        """The grid fields' node boxes, shape (B + G, 6), int: those the latest P2G wrote (empty between
        ``clear_grids`` and the next P2G); ``K.region`` says what the rows are."""
        return self._regions[self._region_index]

    @property
    def _region_host(self) -> np.ndarray | None:
        """``region`` in host memory (the CPU; a view), None on CUDA."""
        return None if self._region_hosts is None else self._region_hosts[self._region_index]

    def _settle_region(self) -> None:
        """Leave the boxes in buffer 0 (a device copy if they are in 1), so that each frame's substeps start from
        the same buffer and a captured graph of them stays valid for every replay."""
        if self._region_index == 1:
            wp.copy(self._regions[0], self._regions[1])
            self._region_index = 0

    def _cuda_block_dim(self, chosen: int | None) -> int:
        """Threads per block of the particle kernels (``SolverOptions.cuda_block_dim``); 256 on the CPU (unused)."""
        if chosen is not None:
            return int(chosen)
        block = 256
        if self.device.is_cuda:
            blocks_wanted = CUDA_BLOCKS_PER_SM * max(int(getattr(self.device, "sm_count", 1) or 1), 1)
            while block > 32 and -(-self.num_particles // block) < blocks_wanted:
                block //= 2
        return block

    @staticmethod
    def _kinematic_mass_is_physics_mass(kinematic_field: np.ndarray, contact_field: np.ndarray, num_fields: int) -> bool:
        """Whether every kinematic field g holds exactly the particles of contact field g (then its mass is
        that field's physics mass, node for node and bit for bit)."""
        return num_fields > 0 and all(np.array_equal(kinematic_field == g, contact_field == g) for g in range(num_fields))

    def _setup_cpu_chunks(self, threads: int | None) -> None:
        """The CPU threads (``SolverOptions.cpu_threads``): G2P's particle ranges, each with its own health
        record (folded into the solver's after every G2P), and the grid slabs' contact-impulse sums."""
        n, dev = self.num_particles, self.device
        self._workers = (_cpu_workers() if threads is None else int(threads)) if dev.is_cpu else 1
        count = max(1, min(self._workers, n // max(MIN_CHUNK_PARTICLES, 1)))
        edges = np.linspace(0, n, count + 1).round().astype(np.int64)
        self._chunks = tuple((int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]))
        self._chunk_health = [_make_health_view(wp.full(2, _INT_MAX, dtype=int, device=dev), wp.zeros(1, dtype=float, device=dev),
                                           wp.zeros(1, dtype=int, device=dev), lo) for lo, _ in self._chunks[1:]]
        if count > 1:
            log.info("CPU G2P: %d chunks of ~%d particles, one thread each", count, n // count)
        self._slab_grids = []  # per grid slab after the first: the grids with a contact-impulse sum of its own
        if dev.is_cpu and self._active_region:
            for _ in range(GRID_SLABS - 1):
                g = K.structs.Grids()
                for name in ("origin", "dx", "inv_dx", "lower", "upper", "node", "kinematic_node", "kinematic_body"):
                    setattr(g, name, getattr(self._grids, name))
                g.contact_impulse = wp.zeros(self.num_bodies, dtype=wp.vec3, device=dev)
                self._slab_grids.append(g)

    def particles_to_grid(self, dt: float, state: State | None = None) -> None:
        """P2G of ``state`` (None = ``self.state``): mass, momentum and stress into the physics grid;
        kinematic velocity into the kinematic grids; with ``active_region`` the box of the nodes
        written (``grid_region``). On the CPU with threads (``cpu_threads``) the physics and the kinematic
        scatter are two launches on two threads: different arrays, each summed in particle order, so the
        result is the one launch's bit for bit. (A scatter split by particles would need a grid per thread
        and their sum, which cost what the threads saved: ``bench/NOTES.md``.)"""
        s = self.state if state is None else state
        # The fields' boxes: folded by P2G, particle by particle on the CPU, reduced per thread block first on CUDA
        # (per-particle atomics cost more there than the box saved; bench/NOTES.md).
        mode = K.transfer.REGION_OFF
        if self._active_region:
            mode = K.transfer.REGION_BLOCKS if self._box_on_device else K.transfer.REGION_PARTICLES
        common = [self.model.device_view(), s.device_view(), self._grids, self._params, dt, mode, self.region,
                  self._grid_fields]
        if mode == K.transfer.REGION_BLOCKS:  # the launch rounded up to whole blocks, each reducing its box
            block = self._particle_block_dim
            wp.launch(K.transfer.p2g, -(-self.num_particles // block) * block, device=self.device, block_dim=block,
                      inputs=[*common, K.transfer.P2G_BOTH, int(self._shared_scatter)])
        elif self.device.is_cuda:
            wp.launch(K.transfer.p2g, self.num_particles, inputs=[*common, K.transfer.P2G_BOTH, 0], device=self.device,
                      block_dim=self._particle_block_dim)
        else:
            parts = (K.transfer.P2G_BOTH,)
            if (self._workers > 1 and self._grid_fields and self.num_particles >= MIN_SPLIT_P2G_PARTICLES
                    and not self.device.is_capturing):
                parts = (K.transfer.P2G_PHYSICS, K.transfer.P2G_KINEMATIC)
            _run_chunks([(K.transfer.p2g, self.num_particles, [*common, part, 0]) for part in parts], self.device,
                        self._workers)

    def update_grid(self) -> None:
        """Momentum to velocity on both grids; contact, ground and walls on the physics grid; inside
        the physics box only (the whole grid without ``active_region``)."""
        if self._box_on_device:
            wp.launch(K.grid.grid_update_box, self._box_threads, inputs=[self._grids, self._params, self._grid_fields,
                                                                         self.region, self._box_threads], device=self.device)
            return
        slabs = self._grid_slabs(range(self.num_bodies))
        grids = [self._grids, *self._slab_grids]  # slab 0 sums its contact impulses into the solver's, the rest their own
        _run_chunks([(K.grid.grid_update, dim, [grids[i], self._params, self._grid_fields, offset, int(self._active_region),
                                                self.region]) for i, (dim, offset) in enumerate(slabs)], self.device,
                    self._workers)
        for g in self._slab_grids[: len(slabs) - 1]:
            wp.launch(K.grid.fold_contact_impulse, self.num_bodies, inputs=[g.contact_impulse, self.contact_impulse],
                      device=self.device)

    @property
    def _grid_fields(self) -> int:
        """Kinematic grids the grid kernels work on: ``num_fields``, none with ``kinematic_gradient="analytic"``."""
        return 0 if self._analytic_kinematics else self.num_fields

    @property
    def _box_on_device(self) -> bool:
        """Whether the grid kernels size the active box on the device (CUDA, or a graph being captured): a
        fixed launch of ``_box_threads`` threads striding over the box (``K.grid.grid_update_box``)."""
        return self._active_region and (self._region_host is None or self.device.is_capturing)

    def _grid_slabs(self, rows) -> list[tuple[tuple[int, int, int], wp.vec3i]]:
        """``_region_launch(rows)`` split along x into up to ``GRID_SLABS`` slabs where the box is known on the
        host (the CPU with ``active_region``, not capturing); else the one launch."""
        dim, offset = self._region_launch(rows)
        if (not self._slab_grids or self.device.is_capturing or self._region_host is None or dim[0] < 2
                or int(np.prod(dim)) < MIN_SLAB_NODES):
            return [(dim, offset)]
        edges = np.linspace(0, dim[0], min(GRID_SLABS, dim[0]) + 1).round().astype(int)
        return [((int(b - a), dim[1], dim[2]), wp.vec3i(offset[0] + int(a), offset[1], offset[2]))
                for a, b in zip(edges[:-1], edges[1:])]

    def _region_launch(self, rows) -> tuple[tuple[int, int, int], wp.vec3i]:
        """Launch dimensions and node offset of a grid kernel that works inside the boxes ``rows``
        of ``self.region``: on the CPU with ``active_region`` the box holding them (read from host
        memory: CPU launches run synchronously, so this is no synchronisation), else (CUDA, a
        graph being captured, or no active region) the whole grid, the kernel skipping the nodes
        outside the boxes on the device."""
        if not self._active_region or self._region_host is None or self.device.is_capturing:
            return self.grid.shape, wp.vec3i(0, 0, 0)
        box = self._region_host[list(rows)]
        lo, hi = box[:, :3].min(0), box[:, 3:].max(0)
        if np.any(hi < lo):
            return (0, 0, 0), wp.vec3i(0, 0, 0)
        return tuple(int(n) for n in hi - lo + 1), wp.vec3i(*(int(v) for v in lo))

    @property
    def active_region(self) -> bool:
        """Whether the grid work is limited to the active region (``SolverOptions.active_region``
        resolved for this solver's device)."""
        return self._active_region

    def grid_numpy(self) -> dict[str, np.ndarray]:
        """The grids on the host (a copy; diagnostics and tests): ``mass`` (B, *grid) [kg], ``momentum`` (B, *grid,
        3) [kg m/s] (velocity [m/s] after the grid update), ``kinematic_mass`` (G, *grid) (the physics field's
        with ``kinematic_mass_shared``), ``kinematic_momentum`` (G, *grid, 3)."""
        node, kinematic = self.grid_node.numpy(), self.kinematic_node.numpy()
        kinematic_mass = node[: self.num_fields, ..., 3].copy() if self.kinematic_mass_shared else kinematic[..., 3].copy()
        return {"mass": node[..., 3].copy(), "momentum": node[..., :3].copy(), "kinematic_mass": kinematic_mass,
                "kinematic_momentum": kinematic[..., :3].copy()}

    def grid_region(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The box holding the physics fields' node boxes written by the latest P2G (``region`` has each field's
        own), ``(lo, hi)`` inclusive node indices, each shape (3,), int; None when empty. With ``active_region`` off: the whole grid. Reads the
        device (a host synchronisation; diagnostics and tests)."""
        boxes = self.region.numpy()[: self.num_bodies].astype(np.int64)
        boxes = boxes[np.all(boxes[:, 3:] >= boxes[:, :3], axis=1)]
        if not len(boxes):
            return None
        return boxes[:, :3].min(0), boxes[:, 3:].max(0)

    def grid_to_particles(self, dt: float, index: int = 0, state: State | None = None) -> None:
        """G2P into ``state`` (None = ``self.state``): velocity, affine velocity, F update (decoupled
        or basic), plastic return mapping, advection, wall stop, health check (recorded as substep
        ``index``)."""
        s = self.state if state is None else state
        if len(self._chunks) == 1 or self.device.is_capturing:  # a capture records this thread's launches only
            wp.launch(K.transfer.g2p, self.num_particles, device=self.device, inputs=[
                self.model.device_view(), s.device_view(), self._grids, self._params, dt, int(index), self._health_view],
                block_dim=self._particle_block_dim)
            return
        health = [self._health_view, *self._chunk_health]
        models, states = self.model.chunk_views(self._chunks), s.chunk_views(self._chunks)
        _run_chunks([(K.transfer.g2p, hi - lo, [models[c], states[c], self._grids, self._params, dt, int(index), health[c]])
                     for c, (lo, hi) in enumerate(self._chunks)], self.device, self._workers)
        for h in self._chunk_health:
            wp.launch(K.transfer.fold_health, 1, inputs=[h, self._health_view], device=self.device)

    # ---------------------------------------------------------------- one frame
    def choose_substeps(self) -> int:
        """Substeps for the coming frame: fixed, or from CFL (max speed) and the elastic wave speed."""
        o = self.options
        plan = self.frame_plan
        if plan is not None and not plan.live.any():
            return 0  # nothing to simulate this frame (skip_idle)
        if o.substeps is not None:
            return int(o.substeps)
        self._speed.zero_()
        wp.launch(K.transfer.max_speed, self.num_particles, device=self.device,
                  inputs=[self.state.v, self.model.body, self.state.body_live, self._speed])
        vmax = float(self._speed.numpy()[0])
        wave_speed = self.wave_speed if plan is None else float(self.body_wave_speed[plan.live].max())
        limits = [o.frame_dt]
        if vmax > 0:
            limits.append(o.cfl * self.grid.dx / vmax)
        if wave_speed > 0:
            limits.append(o.wave_safety * self.grid.dx / wave_speed)
        n = int(math.ceil(o.frame_dt / min(limits) - 1e-9))
        if n > o.max_substeps:
            raise SimulationError(
                f"frame {self.frame}: {n} substeps needed (max speed {vmax:.3g} m/s, wave speed "
                f"{wave_speed:.3g} m/s, dx {self.grid.dx} m) exceeds max_substeps={o.max_substeps}")
        return max(n, 1)

    def run_substeps(self, n: int, dt: float, on_substep=None) -> None:
        """``n`` substeps of ``dt`` seconds. On CUDA the sequence is captured once per ``n`` as a graph
        and replayed (the state arrays are updated in place, so the graph stays valid).

        ``on_substep(index)``, if given, is called on the host after each substep (diagnostics and
        tests; it turns graph replay off for these substeps).
        """
        self._settle_region()
        if self.device.is_cuda and self.use_cuda_graphs and on_substep is None:
            graph = self._graphs.get(n)
            if graph is None:
                with wp.ScopedCapture(device=self.device) as capture:
                    for i in range(n):
                        self.substep(dt, i, n)
                    self._settle_region()
                graph = self._graphs[n] = capture.graph
            wp.capture_launch(graph)
        else:
            for i in range(n):
                self.substep(dt, i, n)
                if on_substep is not None:
                    on_substep(i)
            self._settle_region()

    def begin_frame(self) -> None:
        """The once-per-frame kinematic update (Kabsch, next pose, LBS, kinematic velocity), if driven.

        After it, ``bone_transforms(rig)`` (``device_bone_transforms()`` on the device) holds the bone
        transforms recovered for the state at the start of the frame (what a renderer needs for the
        limbs' rotation).
        """
        t0 = time.perf_counter()
        if self.driver is not None:
            self.driver.update(self.frame, self.state, self.control)
        if self.idle is not None:
            self.idle.plan(self.frame, self.state, self.control, self.model)
        wp.synchronize_device(self.device)
        self.timing.kinematic_s += time.perf_counter() - t0

    def finish_frame(self, on_substep=None) -> int:
        """Run the frame's substeps; returns their number. Raises ``SimulationError`` on NaN/Inf or a
        speed above ``max_speed_mps`` (see ``check_health``). ``on_substep``: see ``run_substeps``."""
        t1 = time.perf_counter()
        n = self.choose_substeps()
        dt = self.options.frame_dt / max(n, 1)
        self.reset_health()
        if n:
            self.run_substeps(n, dt, on_substep)
            self.timing.dt_history.append(dt)
        if self.idle is not None:  # the skipped bodies' frame: LBS for avatars, rest for sleeping objects
            self.idle.advance(self.state, self.model, self._lower, self._upper)
        log.debug("frame %d: %d substeps of %.3g s", self.frame, n, dt)
        self.complete_frame(n)
        self.timing.substep_s += time.perf_counter() - t1
        self.timing.substeps += n
        self.timing.frames += 1
        return n

    def complete_frame(self, count: int) -> None:
        """Close a frame whose ``count`` substeps were run since ``reset_health`` (``finish_frame``,
        or a caller timing ``choose_substeps`` and ``run_substeps`` itself): ``check_health(count)``,
        then the frame counter advances (``frame_index``). Timing is left to the caller."""
        self.check_health(count)
        self.frame += 1

    def advance_frame(self, on_substep=None) -> int:
        """``begin_frame()`` then ``finish_frame()``: simulate one frame, return its substep count."""
        self.begin_frame()
        return self.finish_frame(on_substep)

    @property
    def frame_plan(self) -> FramePlan | None:
        """Which bodies the current frame simulates (``SolverOptions.skip_idle``; set by ``begin_frame``),
        None without ``skip_idle``. ``idle.history`` holds every frame's."""
        return self.idle.history[-1] if self.idle is not None and self.idle.history else None

    def _label(self, particle: int) -> str:
        label = int(self.labels[particle])
        return repr(self.label_names[label]) if label >= 0 else "unlabelled"

    def reset_health(self) -> None:
        """Clear the device-side record of bad particles (``finish_frame`` does this every frame)."""
        self._health.fill_(_INT_MAX)
        self._health_speed.zero_()

    def check_health(self, count: int | None = None) -> None:
        """Read the device-side record of the substeps run since ``reset_health`` (one host sync)
        and raise ``SimulationError`` naming the frame, the first bad substep (of ``count``), the
        smallest bad particle index of that substep, its label and what was wrong."""
        substep, key = (int(v) for v in self._health.numpy())
        if substep == _INT_MAX:
            return
        particle, code = divmod(key, K.transfer.HEALTH_CODES)
        of = f" of {count}" if count is not None else ""
        if code == K.transfer.HEALTH_SPEED:
            what = (f"a speed above max_speed_mps={self.options.max_speed_mps:g} m/s (fastest such particle "
                    f"{float(self._health_speed.numpy()[0]):.4g} m/s)")
        else:
            what = _HEALTH_WHAT[code]
        raise SimulationError(f"frame {self.frame}: particle {particle} (label {self._label(particle)}) has {what} "
                              f"after substep {substep}{of}")

    def check_finite(self) -> None:
        """Scan the current state; raise ``SimulationError`` naming the frame, the first particle whose
        x, v or F is not finite and its label (``finish_frame`` uses the cheaper ``check_health``)."""
        self._first_bad.fill_(self.num_particles)
        s = self.state
        wp.launch(K.transfer.find_nonfinite, self.num_particles, inputs=[s.x, s.v, s.F, self._first_bad], device=self.device)
        bad = int(self._first_bad.numpy()[0])
        if bad < self.num_particles:
            raise SimulationError(f"frame {self.frame}: particle {bad} (label {self._label(bad)}) has a non-finite "
                                  "position, velocity or F")

    # ---------------------------------------------------------------- read back
    @property
    def escaped_count(self) -> int:
        """How many particle updates were stopped at the domain walls so far."""
        return int(self.escaped.numpy()[0])

    # ---------------------------------------------------------------- checkpoints
    #: What ``state_dict`` saves: the time-varying device arrays (``State``, the driver's recovered and
    #: commanded transforms, the contact and escape sums) by name. The grids are not: every substep
    #: clears what the previous one wrote before its P2G, so a fresh solver's zero grids continue alike.
    _CHECKPOINT_ARRAYS = ("state.x", "state.v", "state.C", "state.F", "state.kinematic_velocity", "state.kinematic_C",
                          "state.body_live", "driver.current", "driver.following", "driver.tracked",
                          "driver.estimated", "driver.recovery_velocity", "contact_impulse", "escaped")

    def state_dict(self) -> dict:
        """Everything that evolves, as host copies, at a frame boundary (between ``finish_frame`` and the
        next ``begin_frame``): ``load_state_dict`` on a solver built from the same particles, grid,
        options and rigs continues exactly as this one (bit-identical on the CPU). Arrays by name
        (``_CHECKPOINT_ARRAYS``) plus ``frame``, the timing counters and the idle planner's host state."""
        out = {}
        for name in self._CHECKPOINT_ARRAYS:
            owner, _, attr = name.rpartition(".")
            holder = getattr(self, owner) if owner else self
            if holder is not None:
                out[name] = getattr(holder, attr).numpy().copy()
        t = self.timing
        out["frame"] = self.frame
        out["timing"] = {"substeps": t.substeps, "frames": t.frames, "substep_s": t.substep_s,
                         "kinematic_s": t.kinematic_s, "dt_history": list(t.dt_history)}
        if self.idle is not None:
            out["idle"] = self.idle.state_dict()
        return out

    def load_state_dict(self, saved: dict) -> None:
        """Continue from ``state_dict()`` of a solver of the same scene and options (arrays assigned in
        place, so captured CUDA graphs stay valid). Raises ``ValueError`` naming an array whose shape
        does not match (a checkpoint of another scene)."""
        for name in self._CHECKPOINT_ARRAYS:
            owner, _, attr = name.rpartition(".")
            holder = getattr(self, owner) if owner else self
            if holder is None:
                continue
            target = getattr(holder, attr)
            value = np.asarray(saved[name])
            if value.shape != target.numpy().shape:
                raise ValueError(f"checkpoint array {name}: shape {value.shape}, this solver's is {target.numpy().shape} "
                                 "(a checkpoint of another scene)")
            target.assign(value)
        self.frame = int(saved["frame"])
        t = saved["timing"]
        self.timing = SolverTiming(int(t["substeps"]), int(t["frames"]), float(t["substep_s"]), float(t["kinematic_s"]),
                                   list(t["dt_history"]))
        if self.idle is not None:
            self.idle.load_state_dict(saved["idle"])

    def take_contact_impulses(self) -> np.ndarray:
        """The momentum [N s] each physics field (body) has received from the others through multi-field
        contact since the previous call (or the start), shape (B, 3), float64; zeroes the device sums.
        All zero with one field (``contact: shared``: there the bodies share one velocity per node and
        no exchange between them is resolved). Reads the device (one host synchronisation; call it once
        per frame, not per substep)."""
        out = self.contact_impulse.numpy().astype(np.float64)
        self.contact_impulse.zero_()
        return out

    def positions(self) -> np.ndarray:
        return self.state.x.numpy()

    def velocities(self) -> np.ndarray:
        return self.state.v.numpy()

    def deformation_gradients(self) -> np.ndarray:
        return self.state.F.numpy()

    def stress_norms(self) -> np.ndarray:
        """Frobenius norm [Pa] of each particle's Kirchhoff stress (its material's, from the current F),
        shape (P,), float32 (one launch and a host copy; diagnostics and exports)."""
        if self._stress_norm is None:
            self._stress_norm = wp.zeros(self.num_particles, dtype=float, device=self.device)
        wp.launch(K.transfer.kirchhoff_stress_norm, self.num_particles, device=self.device,
                  inputs=[self.model.device_view(), self.state.F, self._stress_norm])
        return self._stress_norm.numpy()

    def set_positions(self, x: np.ndarray) -> None:
        """Overwrite the particle positions [m], shape (P, 3), float32 (in place: graphs stay valid)."""
        self.state.x.assign(np.asarray(x, np.float32))

    def set_velocities(self, v: np.ndarray) -> None:
        """Overwrite the particle velocities [m/s], shape (P, 3), float32 (in place)."""
        self.state.v.assign(np.asarray(v, np.float32))

    @property
    def frame_index(self) -> int:
        """Frames simulated so far, i.e. the frame the next ``begin_frame`` starts."""
        return self.frame

    @property
    def num_rigs(self) -> int:
        """Kinematic rigs (driven avatars) of the scene; 0 = no kinematic driver."""
        return len(self._rigs)

    def _rig(self, rig: int) -> KinematicRig:
        if not 0 <= rig < len(self._rigs):
            raise ValueError(f"rig must lie in [0, {len(self._rigs) - 1}] (the solver's rigs), got {rig}")
        return self._rigs[rig]

    def joint_offset(self, rig: int) -> int:
        """Index of rig ``rig``'s first joint among all rigs' joints (``device_bone_transforms``)."""
        self._rig(rig)
        return int(self.driver.joint_offsets[rig])

    def bone_transforms(self, rig: int) -> np.ndarray:
        """Rig ``rig``'s bone transforms recovered by the latest ``begin_frame`` (before the first: the
        motion's first targets), world from canonical, shape (J, 4, 4), float32 (a host copy)."""
        start = self.joint_offset(rig)
        return self.state.bone_transforms.numpy().reshape(-1, 4, 4)[start: start + self._rigs[rig].num_joints]

    def root_position(self, rig: int, x: np.ndarray | None = None) -> np.ndarray:
        """World position [m] of rig ``rig``'s root joint in the simulated state, shape (3,), float64
        (``sim.kinematics.rig_root_position`` of the recovered bone transforms; ``x``: positions [m],
        shape (P, 3), for a rig without pivots; None = ``positions()``)."""
        r = self._rig(rig)
        transforms = self.bone_transforms(rig) if r.heads is not None else None
        return rig_root_position(r, transforms, self.positions() if x is None and transforms is None else x)

    def device_positions(self) -> wp.array:
        """The live particle positions [m] on the device, shape (P,), wp.vec3 (updated in place; do not write)."""
        return self.state.x

    def device_deformation_gradients(self) -> wp.array:
        """The live deformation gradients on the device, shape (P,), wp.mat33 (updated in place; do not write)."""
        return self.state.F

    def device_bone_transforms(self) -> wp.array | None:
        """The live recovered bone transforms of all rigs on the device, shape (J_total,), wp.mat44 (rig
        ``r``'s joints from ``joint_offset(r)``; updated in place by ``begin_frame``); None without rigs."""
        return self.state.bone_transforms

    # ---------------------------------------------------------------- timing hooks
    def estimate_bones(self) -> bool:
        """Kabsch for every joint of every rig on the current state (what ``begin_frame`` starts with;
        for timing). Returns False, doing nothing, without rigs."""
        if self.driver is None:
            return False
        self.driver.estimate_bones(self.state.x)
        return True

    def substep_regions(self, dt: float) -> dict:
        """The regions of one substep of ``dt`` [s] in order, name -> callable of no arguments
        (``kinematic_substep`` with ``kinematic_interpolation="substep"``, then ``clear``, ``p2g``,
        ``grid_update``, ``g2p``); run all of them in order to advance the state by one substep."""
        out = {}
        if self._interpolate:
            out["kinematic_substep"] = lambda: self.driver.substep_velocity(self.state, 0, 1, dt, self.control)
        out.update(clear=self.clear_grids, p2g=lambda: self.particles_to_grid(dt), grid_update=self.update_grid,
                   g2p=lambda: self.grid_to_particles(dt))
        return out

    @contextlib.contextmanager
    def without_kinematic_grids(self):
        """Within the block the solver runs without its kinematic grids (for the benchmark's
        ablation): every particle undriven on the grids (P2G skips the kinematic scatter, the grid
        update the kinematic normalisation, G2P the kinematic gather and the decoupled F update).
        Same state and arrays otherwise; the kinematic driver still runs."""
        if self._no_fields is None:
            self._no_fields = wp.full(self.num_particles, -1, dtype=int, device=self.device)
        saved = self.kinematic_field, self.num_fields
        self.kinematic_field, self.num_fields = self._no_fields, 0
        try:
            yield self
        finally:
            self.kinematic_field, self.num_fields = saved
            # Nothing cleared the kinematic grids or kept their boxes within the block: start them afresh.
            self.kinematic_node.zero_()
            if self._active_region and self.num_fields:
                for region in self._regions:
                    wp.launch(K.region.region_reset, self.num_fields, inputs=[region, self.num_bodies], device=self.device)
