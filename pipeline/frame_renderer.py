"""Frames of a run: the configured cameras per frame, the ground, and one video writer per camera.

``FrameRenderer(cfg, scene, solver, out_dir, device)`` draws the deformed Gaussians of a frame from every
camera (SH colours on the device in each Gaussian's rotated frame, the ground checkerboard concatenated on
the device, only the uint8 frame downloaded) and appends it to the camera's video (``video.mp4`` for the
first camera, ``<name>.mp4`` for the others; optional PNG frames and ``gallery.png``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .config import Config

__all__ = ["FrameCameras", "FrameRenderer", "avatar_root_position"]


def avatar_root_position(scene, solver, avatar: int, x: np.ndarray) -> np.ndarray:
    """World position [m] of ``avatar``'s root joint in the simulated state, shape (3,), float64
    (``sim.kinematics.rig_root_position``: the solver's recovered root transform on the root's pivot
    when the solver drives rigs, else the mean of the root's bone particles in ``x`` [m], (N, 3))."""
    from sim.kinematics import rig_root_position

    a = scene.avatars[avatar]
    transforms = solver.bone_transforms(a.rig) if solver.num_rigs > 0 else None
    return rig_root_position(scene.rigs[a.rig], transforms, x)


class FrameCameras:
    """The configured cameras (``render.cameras``), one ``render.Camera`` each per frame.

    ``static``: fixed; ``orbit``: ``render.OrbitPath`` (azimuth advancing by ``azimuth_speed_dps *
    sim.frame_dt_s`` per frame); ``follow``: ``render.FollowCamera`` fed the avatar's simulated root
    (``avatar_root_position``), so ``camera_for_frame`` must be called once per frame, in order.
    ``fx``/``fy``/``cx``/``cy`` replace the fov's intrinsics (``render.with_intrinsics``).
    """

    def __init__(self, cfg: Config, scene, solver) -> None:
        from render import AUTO_DIRECTION, Camera, FollowCamera, OrbitPath, auto_camera, framing_distance

        self.scene, self.solver = scene, solver
        r = cfg.render
        self.names = [c.name for c in r.cameras]
        self.configs = list(r.cameras)
        self.paths = []
        points = scene.camera_points
        centre = 0.5 * (points.min(0) + points.max(0))
        direction = np.asarray(AUTO_DIRECTION) / np.linalg.norm(AUTO_DIRECTION)
        for i, c in enumerate(r.cameras):
            view = dict(fov_deg=c.fov_deg, width=r.width, height=r.height)
            intrinsics = dict(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy)
            if c.type == "static":
                if c.eye_m is None:
                    self.paths.append(auto_camera(points, up=c.up, target=c.target_m, **view, **intrinsics))
                else:
                    target = c.target_m if c.target_m is not None else points.mean(0)
                    self.paths.append(Camera.look_at(c.eye_m, target, up=c.up, **view))
            elif c.type == "orbit":
                center = centre if c.center_m is None else np.asarray(c.center_m, dtype=np.float64)
                radius = c.radius_m if c.radius_m is not None else framing_distance(
                    points, center, margin=1.05, **view, **intrinsics)
                self.paths.append(OrbitPath(center, radius, c.azimuth_deg, c.elevation_deg, c.azimuth_speed_dps,
                                            cfg.sim.frame_dt_s, up=c.up, **view))
            else:
                if not 0 <= c.avatar < len(scene.avatars):
                    raise ValueError(f"render.cameras[{i}].avatar: must lie in [0, {len(scene.avatars) - 1}] "
                                     f"(the scene's avatars), got {c.avatar}")
                offset = c.offset_m
                if offset is None:
                    x0 = scene.particles.positions
                    root = avatar_root_position(scene, solver, c.avatar, x0)
                    a = scene.avatars[c.avatar]
                    body = x0[scene.rigs[a.rig].driven_particles[: a.num_surface]]
                    offset = framing_distance(body, root, margin=1.1, **view, **intrinsics) * direction
                self.paths.append(FollowCamera(offset, smoothing=c.smoothing, up=c.up, **view))

    def camera_for_frame(self, frame: int, x: np.ndarray) -> list[tuple[str, object]]:
        """``(name, Camera)`` of every camera for ``frame``; ``x``: the frame's particle positions [m], (N, 3)."""
        from render import with_intrinsics

        cams = []
        for c, path in zip(self.configs, self.paths):
            if c.type == "orbit":
                cam = path.camera(frame)
            elif c.type == "follow":
                cam = path.update(avatar_root_position(self.scene, self.solver, c.avatar, x))
            else:
                cam = path
            cams.append((c.name, with_intrinsics(cam, c.fx, c.fy, c.cx, c.cy)))
        return cams


class FrameRenderer:
    """Cameras, ground and video writers of a run (module docstring).

    Attributes:
        names: Camera names, in the config's order.
        seconds: Wall time spent deforming and rendering so far [s].
    """

    def __init__(self, cfg: Config, scene, solver, out_dir: str | Path, device: str, segment_dir: Path | None = None) -> None:
        """``segment_dir``: write each camera's video in segments there (``cut_segment`` finishes one,
        ``close`` joins them into the run's videos); None: straight into the videos."""
        import warp as wp

        from render import ground_checkerboard

        self.cfg, self.device, self.out = cfg, device, Path(out_dir)
        self.cameras = FrameCameras(cfg, scene, solver)
        self.names = self.cameras.names
        self.ground = None
        if cfg.render.ground:
            lo, hi = scene.grid.lower, scene.grid.upper
            ground = ground_checkerboard(tile_m=cfg.render.ground_tile_m, box=(lo[0], hi[0], lo[2], hi[2]))
            self.ground = tuple(wp.array(a, dtype=t, device=device)  # uploaded once, concatenated on the device
                                for a, t in zip(ground, (wp.vec3, wp.mat33, wp.vec3, float)))
        self.fps = 1.0 / cfg.sim.frame_dt_s
        self.paths = [self.out / ("video.mp4" if i == 0 else f"{name}.mp4") for i, name in enumerate(self.names)]
        self.segment_dir = segment_dir
        #: Per camera, the finished segments (file names in ``segment_dir``).
        self.segments: list[list[str]] = [[] for _ in self.names]
        self.writers = self._new_writers()
        self.seconds = 0.0
        self.last_cameras: list = []

    def _new_writers(self) -> list:
        from render import VideoWriter

        if self.segment_dir is None:
            return [VideoWriter(path, self.fps) for path in self.paths]
        k = len(self.segments[0]) if self.segments else 0
        return [VideoWriter(self.segment_dir / f"{i}.{k:04d}.mp4", self.fps) for i in range(len(self.names))]

    @property
    def videos(self) -> list[Path]:
        return list(self.paths)

    def cut_segment(self) -> list[list[str]]:
        """Finish the current segment of every camera (a checkpoint); returns all finished segments."""
        if self.segment_dir is not None and self.writers and self.writers[0].num_frames:
            for w, done in zip(self.writers, self.segments):
                w.close()
                done.append(w.path.name)
            self.writers = self._new_writers()
        return [list(s) for s in self.segments]

    def resume(self, segments: list[list[str]], cameras: list) -> None:
        """Continue after the checkpointed ``segments`` with the checkpointed camera paths."""
        for w in self.writers:
            w.abort()
        self.segments = [list(s) for s in segments]
        self.cameras.paths = cameras
        self.writers = self._new_writers()

    def _join_segments(self) -> None:
        from render import concat_videos

        if self.segment_dir is None:
            return
        for done, path in zip(self.segments, self.paths):
            if done:
                concat_videos([self.segment_dir / name for name in done], path)

    def render(self, frame: int, x: np.ndarray, deformer):
        """Deform the Gaussians to ``x`` (the frame's particle positions [m], (N, 3); the follow cameras
        track the avatar's root in them) with ``deformer`` (``pipeline.deform.GaussianDeformer``), draw
        ``frame`` from every camera and append it to the videos. Returns the deformed Gaussians; the
        frame's ``(name, Camera)`` pairs are left in ``last_cameras``."""
        from render import colors_from_sh_device, concatenate_gaussians, rasterize, write_png

        t0 = time.perf_counter()
        g = deformer(x)
        rot = g.rotations if g.sh.shape[1] > 1 else None
        r = self.cfg.render
        self.last_cameras = self.cameras.camera_for_frame(frame, x)
        for (name, cam), writer in zip(self.last_cameras, self.writers):
            # SH colours on the device, each Gaussian's view direction in the rotation of its M
            colors = colors_from_sh_device(g.device_sh, g.device_means, cam.position, rot)
            parts = [(g.device_means, g.covariances, colors, g.device_opacities)]
            if self.ground is not None:
                parts.append(self.ground)
            # only the uint8 frame leaves the device (converted there exactly as render.to_uint8)
            splats = concatenate_gaussians(*parts) if len(parts) > 1 else parts[0]
            rgb = rasterize(*splats, cam, r.background, device=self.device, outputs=("rgb8",)).rgb8
            writer.append(rgb)
            if r.save_frames:
                write_png(self.out / "frames" / name / f"{frame:05d}.png", rgb)
        self.seconds += time.perf_counter() - t0
        return g

    def close(self) -> None:
        """Finish the videos and write ``gallery.png`` (when configured)."""
        if self.segment_dir is None:
            for w in self.writers:
                w.close()
        else:
            self.cut_segment()
            self._join_segments()
        if self.writers and self.cfg.render.gallery:
            from render import gallery

            gallery(dict(zip(self.names, self.paths)), self.out / "gallery.png")

    def keep_partial(self) -> None:
        """After a simulation error: finish the videos that have frames, remove the empty ones."""
        if self.segment_dir is None:
            for w in self.writers:
                w.close() if w.num_frames else w.abort()
            return
        self.cut_segment()
        for w in self.writers:
            w.abort()
        self._join_segments()

    def abort(self) -> None:
        """Remove the unfinished videos (nothing half-written is left; finished segments stay)."""
        for w in self.writers:
            w.abort()

    def summary(self) -> str:
        from render import read_video_frame_count

        if self.segment_dir is None:
            return ", ".join(f"{w.path.name} ({w.num_frames} frames)" for w in self.writers if w.num_frames) or "no video"
        return ", ".join(f"{p.name} ({read_video_frame_count(p)} frames)" for p in self.paths if p.is_file()) or "no video"
