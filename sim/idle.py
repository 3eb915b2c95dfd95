"""Skip what the scene doesn't need (``SolverOptions.skip_idle``): per frame, which bodies are simulated.

With the decoupled method and exact kinematics, a driven avatar that touches nothing and carries no
response moves exactly as its LBS target: simulating it is wasted work. Each frame, after the
kinematic update, ``IdlePlanner.plan`` decides per body (an avatar or an object, ``ParticleSet.body``):

* **Who may meet whom.** Every particle flags the stencil base nodes of its path ``x + t v + t^2 g / 2``
  through the frame; two bodies whose flags come within ``reach`` nodes of each other may meet, and both
  are simulated: 2 nodes (their stencils share a node: the only place where bodies interact, in a shared
  grid and in multi-field contact alike, which resolves a node where two fields both have mass) plus
  ``MARGIN_NODES`` for what a contact elsewhere may change in their paths within the frame.
* **Avatars.** An avatar is skipped only when it is *settled*: its driven particles within
  ``tolerance_m`` of their LBS targets on average and ``SETTLED_MAX`` times that at most, no response
  speed ``|v - v_k|`` above ``SETTLED_MAX * tolerance_m`` per frame; it has no drive weakened by a
  soft region, no gravity of its own, and the ground does not stop it (no particle ends the frame
  below it). A skipped avatar moves by LBS alone (``K.idle.advance_idle``: ``x += frame_dt v_k``,
  ``v = v_k``, ``C = C_k``, F kept): what the simulation does to a body nothing touches and that
  carries no response, so skipping starts and ends with no seam; the small offsets a settled avatar
  still has from its pose are carried along (and pose recovery keeps pulling them in).
* **Objects.** An object is simulated (alone it costs only its own particles and a small grid box)
  until it is at rest with no avatar or moving object near it; then it sleeps (frozen, ``v = 0``) until
  one comes near. At rest: over the last ``SLEEP_FRAMES`` frames its centre of mass went nowhere (the
  means of the window's first and second halves within ``tolerance_m``) and stayed within
  ``SETTLED_MAX * tolerance_m`` of where it was, and no particle moved more than that per frame. An
  elastic ball resting on the ground keeps bouncing on it by a few mm (MPM barely damps it); that
  counts as rest, a slow roll does not. An object in free flight (nothing near, its path clear of the
  ground and the walls, moving as a stress-free translation: every particle within ``tolerance_m`` per
  frame of its mean velocity, ``|F - I| <= FREE_FLIGHT_STRAIN``) moves ballistically, with no grid.

The transfers skip the particles of a body that is not simulated (``State.body_live``), the grid
work follows (the active region holds only the simulated bodies), and a frame with no simulated body
runs no substep. One host read per frame (the planner's small arrays); nothing inside the substeps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import _kernels as K

__all__ = ["IdlePlanner", "FramePlan", "MARGIN_NODES", "SETTLED_MAX", "SLEEP_FRAMES", "FREE_FLIGHT_STRAIN"]

#: Nodes added to the reach of the contact test for paths a contact bends within the frame.
MARGIN_NODES = 1
#: A settled avatar's largest particle deviation [m], and response over a frame [m], in tolerances (its
#: mean deviation is at most one tolerance): impacts leave a few particles (a shoe's sole, a fingertip)
#: lagging long after the body has settled.
SETTLED_MAX = 10.0
#: Frames an object must stay at rest (less than the tolerance of motion over all of them) to sleep.
SLEEP_FRAMES = 10
#: Largest entry of ``|F - I|`` of an object moved ballistically (a stress-free body: a strained one
#: would start to vibrate).
FREE_FLIGHT_STRAIN = 1.0e-3


@dataclass
class FramePlan:
    """What one frame simulates.

    Attributes:
        live: Per body, whether it is simulated, shape (B,), bool.
        reasons: Per body, why it is simulated (``"contact"``, ``"unsettled"``, ``"ground"``,
            ``"always"``: soft region, own gravity or a method that needs it; ``"awake"``: an object
            not at rest; ``"fast"``: a particle above the speed bound, for the health check to stop the run) or why not (``"settled"``, ``"asleep"``, ``"ballistic"``), one str each.
        deviation: Per avatar, how far it is from settling: ``(mean distance [m], largest distance [m],
            largest response speed times frame_dt [m])`` of its driven particles from their LBS targets
            (settled: at most ``(1, SETTLED_MAX, SETTLED_MAX)`` tolerances), shape (R, 3).
    """

    live: np.ndarray
    reasons: list[str]
    deviation: np.ndarray


class IdlePlanner:
    """Per-frame choice of the bodies to simulate (see the module docstring).

    Args:
        body: Body of each particle, shape (P,), int32 (avatars ``0..R-1`` first, their rig index).
        num_rigs: R, the number of driven avatars.
        always_live: Per body, simulate it whatever happens (shape (B,), bool): e.g. an avatar with a
            soft region or its own gravity.
        driver: The solver's ``KinematicDriver`` (None without avatars).
        rig_sizes: Driven particles per rig, shape (R,).
        grid_origin: Lowest grid node [m], shape (3,); ``grid_shape``: nodes per axis; ``dx``: spacing [m].
        wall_cells: The grid's wall thickness [cells] (``GridSpec.wall_cells``).
        max_speed_mps: The solver's speed bound: a body with a faster particle is simulated, so that the
            substeps' health check stops the run as it would without skipping.
        frame_dt: Frame duration [s]; ``gravity``: [m/s^2], shape (3,); ``ground_y``: ground height [m].
        tolerance_m: Largest deviation [m] from its target of an avatar that is skipped (and how far
            a sleeping object may have moved over ``SLEEP_FRAMES`` frames).
        device: Warp device.
    """

    def __init__(self, body: np.ndarray, num_rigs: int, always_live: np.ndarray, driver, rig_sizes, grid_origin,
                 grid_shape, dx: float, frame_dt: float, gravity, ground_y: float,
                 tolerance_m: float, device, wall_cells: int = 3, max_speed_mps: float = float("inf")) -> None:
        self.num_rigs = int(num_rigs)
        self.num_bodies = int(body.max()) + 1 if len(body) else max(self.num_rigs, 1)
        self.num_bodies = max(self.num_bodies, self.num_rigs)
        self.always_live = np.zeros(self.num_bodies, bool)
        self.always_live[: len(always_live)] = always_live
        self.driver = driver
        self.frame_dt = float(frame_dt)
        self.tolerance_m = float(tolerance_m)
        self.max_speed = float(max_speed_mps)
        self.gravity = wp.vec3(*(float(g) for g in gravity))
        self.ground_y = float(max(ground_y, -3.0e38))
        self.device = device
        self.inv_dx = 1.0 / float(dx)
        self.reach = 2 + MARGIN_NODES
        self.origin = wp.vec3(*(float(v) for v in grid_origin))
        self.occupancy = wp.zeros((self.num_bodies, *(int(n) for n in grid_shape)), dtype=wp.int8, device=device)
        self.pairs = wp.zeros((self.num_bodies, self.num_bodies), dtype=int, device=device)
        self.below_ground = wp.zeros(self.num_bodies, dtype=int, device=device)
        self._empty_boxes = np.tile(np.array([2**31 - 1] * 3 + [-1] * 3, np.int32), (self.num_bodies, 1))
        self.boxes = wp.array(self._empty_boxes, dtype=int, device=device)
        self.speed = wp.zeros(self.num_bodies, dtype=float, device=device)
        self.moment = wp.zeros(self.num_bodies, dtype=wp.vec4, device=device)
        self.momentum = wp.zeros(self.num_bodies, dtype=wp.vec3, device=device)
        self.mean_velocity = wp.zeros(self.num_bodies, dtype=wp.vec3, device=device)
        self.rigidity = wp.zeros((self.num_bodies, 2), dtype=float, device=device)
        # Free flight: the path's nodes this far from the walls and above the ground.
        margin = int(wall_cells) + self.reach + 1
        self.clear_lo = np.full(3, margin, np.int64)
        self.clear_hi = np.asarray(grid_shape, np.int64) - 1 - margin
        self.origin_y, self.dx = float(grid_origin[1]), float(dx)
        self.deviation = wp.zeros((max(self.num_rigs, 1), 3), dtype=float, device=device)
        self.rig_sizes = np.maximum(np.asarray(rig_sizes, np.int64), 1)
        rig_of_driven = np.repeat(np.arange(self.num_rigs, dtype=np.int32), np.asarray(rig_sizes, np.int64))
        self.rig_of_driven = wp.array(rig_of_driven, dtype=int, device=device)
        self.asleep = np.zeros(self.num_bodies, bool)
        self.centres: list[np.ndarray] = []  # each object's centre of mass [m] at the last frames it was simulated
        #: Each frame's plan, in order (``plan`` appends).
        self.history: list[FramePlan] = []

    def rig_deviation(self, frame: int, state, control) -> np.ndarray:
        """Per rig ``(largest distance [m], mean distance [m], largest response speed [m/s])`` of its
        driven particles from the LBS target of motion frame ``frame`` (``K.idle.driven_deviation``),
        shape (R, 3)."""
        if self.num_rigs == 0:
            return np.zeros((0, 3))
        d = self.driver
        self.deviation.zero_()
        wp.launch(K.idle.driven_deviation, d.driven.shape[0], device=self.device, inputs=[
            control.targets[frame], d.driven, d.canonical, d.skin_indices, d.skin_weights, self.rig_of_driven,
            state.x, state.v, state.kinematic_velocity, self.deviation])
        out = self.deviation.numpy()[: self.num_rigs].astype(np.float64)
        out[:, 1] /= self.rig_sizes[: self.num_rigs]
        return out

    def meetings(self, state, model) -> tuple[np.ndarray, np.ndarray]:
        """``(pairs, below_ground)``: which bodies' paths through the coming frame come near each other,
        shape (B, B), bool, symmetric; which bodies end the frame below the ground, shape (B,), bool."""
        self.occupancy.zero_()
        self.pairs.zero_()
        self.below_ground.zero_()
        self.boxes.assign(self._empty_boxes)
        n = state.x.shape[0]
        wp.launch(K.idle.mark_paths, n, device=self.device, inputs=[
            state.x, state.v, model.body, model.gravity_scale, self.gravity, self.frame_dt, self.origin,
            self.inv_dx, self.ground_y, self.occupancy, self.boxes, self.below_ground])
        # The node-by-node test only where two bodies' boxes, grown by the reach, overlap.
        boxes = self.boxes.numpy().astype(np.int64)
        lo, hi = None, None
        for a in range(self.num_bodies):
            for b in range(a + 1, self.num_bodies):
                x_lo = np.maximum(boxes[a, :3], boxes[b, :3] - self.reach)
                x_hi = np.minimum(boxes[a, 3:], boxes[b, 3:] + self.reach)
                if np.all(x_lo <= x_hi):
                    lo = x_lo if lo is None else np.minimum(lo, x_lo)
                    hi = x_hi if hi is None else np.maximum(hi, x_hi)
        if lo is not None:
            wp.launch(K.idle.neighbour_pairs, tuple(int(v) for v in hi - lo + 1), device=self.device,
                      inputs=[self.occupancy, self.reach, wp.vec3i(*(int(v) for v in lo)), self.pairs])
        pairs = self.pairs.numpy().astype(bool)
        return pairs | pairs.T, self.below_ground.numpy().astype(bool)

    def plan(self, frame: int, state, control, model) -> FramePlan:
        """The bodies to simulate in frame ``frame`` (after the frame's kinematic update, before its
        substeps); writes ``state.body_live``."""
        B, R = self.num_bodies, self.num_rigs
        deviation = self.rig_deviation(frame, state, control)
        pairs, below = self.meetings(state, model)
        self.speed.zero_()
        self.moment.zero_()
        self.momentum.zero_()
        wp.launch(K.idle.body_motion, state.v.shape[0], device=self.device,
                  inputs=[state.x, state.v, model.mass, model.body, self.speed, self.moment, self.momentum])
        speed = self.speed.numpy().astype(np.float64)
        moment = self.moment.numpy().astype(np.float64)
        self.mean_velocity.assign((self.momentum.numpy() / np.maximum(moment[:, 3:], 1e-30)).astype(np.float32))
        self.rigidity.zero_()
        wp.launch(K.idle.body_rigidity, state.v.shape[0], device=self.device,
                  inputs=[state.v, state.F, model.body, self.mean_velocity, self.rigidity])
        internal, strain = self.rigidity.numpy().astype(np.float64).T
        boxes = self.boxes.numpy().astype(np.int64)
        self.centres = (self.centres + [moment[:, :3] / np.maximum(moment[:, 3:], 1e-30)])[-(SLEEP_FRAMES + 1):]

        live = np.zeros(B, bool)
        reasons = [""] * B
        tol = self.tolerance_m
        for r in range(R):
            largest, mean, response = deviation[r]
            settled = mean <= tol and largest <= SETTLED_MAX * tol and response * self.frame_dt <= SETTLED_MAX * tol
            why = ("always" if self.always_live[r] else "fast" if speed[r] > self.max_speed else "unsettled"
                   if not settled else "ground" if below[r] else "contact" if pairs[r].any() else "settled")
            live[r] = why != "settled"
            reasons[r] = why
        objects = range(R, B)
        window = np.array(self.centres)  # (<= SLEEP_FRAMES + 1, B, 3)
        half = len(window) // 2
        drift = np.linalg.norm(window[:half].mean(0) - window[-half:].mean(0), axis=1) if half else np.zeros(B)
        spread = np.linalg.norm(window - window.mean(0), axis=2).max(0)
        at_rest = ((len(window) > SLEEP_FRAMES) & (drift <= tol) & (spread <= SETTLED_MAX * tol)
                   & (speed * self.frame_dt <= SETTLED_MAX * tol))
        moving = live.copy()
        for o in objects:
            moving[o] = not self.asleep[o] and not at_rest[o]
        mode = live.astype(np.int32)
        for o in objects:
            near = bool(np.any(pairs[o] & (moving | (np.arange(B) < R))))
            free = (not pairs[o].any() and internal[o] * self.frame_dt <= tol and strain[o] <= FREE_FLIGHT_STRAIN
                    and bool(np.all(boxes[o, :3] >= self.clear_lo)) and bool(np.all(boxes[o, 3:] <= self.clear_hi))
                    and self.origin_y + self.dx * boxes[o, 1] > self.ground_y + (self.reach + 1) * self.dx)
            if speed[o] > self.max_speed:  # the substeps' health check names it and stops the run
                live[o], reasons[o] = True, "fast"
                self.asleep[o] = False
            elif moving[o] and free and not self.always_live[o]:
                live[o], reasons[o], mode[o] = False, "ballistic", K.idle.BODY_BALLISTIC
            elif self.always_live[o] or moving[o]:
                live[o], reasons[o] = True, "always" if self.always_live[o] else "awake"
            elif near:  # a simulated body, or an avatar (even a skipped one), comes near: wake it
                live[o], reasons[o] = True, "contact"
                self.asleep[o] = False
            else:
                live[o], reasons[o] = False, "asleep"
                self.asleep[o] = True
        mode[live] = K.idle.BODY_SIMULATED
        state.body_live.assign(mode)
        plan = FramePlan(live, reasons, deviation[:, [1, 0, 2]] * [1.0, 1.0, self.frame_dt])
        self.history.append(plan)
        return plan

    def state_dict(self) -> dict:
        """The planner's host state (``MPMSolver.state_dict``)."""
        return {"asleep": self.asleep.copy(), "centres": [c.copy() for c in self.centres],
                "history": [(p.live.copy(), list(p.reasons), p.deviation.copy()) for p in self.history]}

    def load_state_dict(self, saved: dict) -> None:
        self.asleep = np.asarray(saved["asleep"], bool).copy()
        self.centres = [np.asarray(c, np.float64) for c in saved["centres"]]
        self.history = [FramePlan(np.asarray(live, bool), list(reasons), np.asarray(dev, np.float64))
                        for live, reasons, dev in saved["history"]]

    def advance(self, state, model, lower, upper) -> None:
        """The frame of the bodies not simulated (``K.idle.advance_idle``); after the substeps."""
        wp.launch(K.idle.advance_idle, state.x.shape[0], device=self.device, inputs=[
            model.body, state.body_live, self.num_rigs, state.device_view(), model.gravity_scale, self.gravity,
            self.frame_dt, lower, upper, self.ground_y])
