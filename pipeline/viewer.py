"""A browser viewer of a run's exported frames (``scripts/view.py``; the ``viewer`` extra: ``viser``, the viewer
library of the nerfstudio ecosystem, which draws Gaussian splats with WebGL).

What a run folder offers (``scan_run``): ``OUT/ply/<avatar or object>/<frame>.ply`` (``--export-ply``, the
deformed Gaussians), ``OUT/particles/<frame>.ply`` (``--export-particles``: every simulation particle with
its kind), ``OUT/cameras/<frame>.json`` (the run's cameras at each exported frame, when it rendered) and
``config.resolved.yaml`` (frame time, ground). ``RunViewer`` serves them: a frame slider over the exported
frames, play / pause and speed, the Gaussians, the particles by kind (surface, interior, bone, object), the
run's cameras as frustums and the ground, each with a toggle.

The loading functions (``splat_arrays``, ``particle_arrays``, ``camera_poses``) are plain NumPy, tested
against the exporter; only ``RunViewer`` needs viser.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["RunExport", "scan_run", "splat_arrays", "particle_arrays", "camera_poses", "viser_missing", "RunViewer",
           "KIND_COLORS"]

log = logging.getLogger(__name__)

#: Point colour (RGB 0-255) of each particle kind (``pipeline.export.PARTICLE_KINDS``).
KIND_COLORS = {"surface": (150, 150, 150), "interior": (255, 160, 60), "bone": (220, 30, 30), "object": (40, 120, 255)}


@dataclass
class RunExport:
    """The exported frames of a run folder (``scan_run``).

    Attributes:
        out_dir: The run folder.
        frames: Every frame with an export, sorted.
        splats: Per avatar or object name, frame -> its Gaussians' PLY.
        particles: Frame -> the particles' PLY.
        cameras: Frame -> the cameras' JSON.
        frame_dt_s: Simulated time between frames [s] (1/30 when the config is missing).
        ground: Whether the run had a ground plane (y = 0).
    """

    out_dir: Path
    frames: list[int]
    splats: dict[str, dict[int, Path]] = field(default_factory=dict)
    particles: dict[int, Path] = field(default_factory=dict)
    cameras: dict[int, Path] = field(default_factory=dict)
    frame_dt_s: float = 1.0 / 30.0
    ground: bool = True

    @property
    def frame_step(self) -> int:
        """The common step between exported frames (the slider's step)."""
        gaps = np.diff(self.frames)
        return int(np.gcd.reduce(gaps)) if len(gaps) else 1


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    out = {}
    for p in sorted(folder.glob(f"*{suffix}")) if folder.is_dir() else []:
        if p.stem.isdigit():
            out[int(p.stem)] = p
    return out


def scan_run(out_dir: str | Path) -> RunExport:
    """What ``out_dir`` holds to view. Raises ``ValueError`` naming the folder when it is missing or holds no
    exported frame (run with ``--export-ply`` and/or ``--export-particles``)."""
    import yaml

    out = Path(out_dir)
    if not out.is_dir():
        raise ValueError(f"{out}: no such run folder")
    splats = {d.name: _numbered(d, ".ply") for d in sorted((out / "ply").iterdir())} if (out / "ply").is_dir() else {}
    splats = {name: frames for name, frames in splats.items() if frames}
    particles = _numbered(out / "particles", ".ply")
    cameras = _numbered(out / "cameras", ".json")
    frames = sorted(set(particles).union(*(set(f) for f in splats.values())))
    if not frames:
        raise ValueError(f"{out}: no exported frames (OUT/ply/<name>/<frame>.ply or OUT/particles/<frame>.ply); "
                         "run scripts/simulate_and_render.py with --export-ply and/or --export-particles")
    run = RunExport(out, frames, splats, particles, cameras)
    try:
        cfg = yaml.safe_load((out / "config.resolved.yaml").read_text()) or {}
        run.frame_dt_s = float(cfg.get("sim", {}).get("frame_dt_s", run.frame_dt_s))
        run.ground = bool(cfg.get("sim", {}).get("ground", True))
    except (OSError, ValueError, AttributeError, yaml.YAMLError):
        log.info("%s: no readable config.resolved.yaml; assuming 30 fps and a ground plane", out)
    return run


def splat_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """A 3DGS PLY as viser draws it: ``centers`` (N, 3) [m], ``covariances`` (N, 3, 3) [m^2], ``rgbs`` (N, 3)
    in [0, 1] (the view-independent SH band), ``opacities`` (N, 1)."""
    from gaussians.core.ply import read_ply

    cloud = read_ply(path)
    return {"centers": cloud.means.astype(np.float32), "covariances": cloud.covariances(),
            "rgbs": np.clip(cloud.base_colors(), 0.0, 1.0), "opacities": cloud.opacities[:, None].astype(np.float32)}


def particle_arrays(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``(positions (P, 3) [m], kinds (P,), kind names)`` of a particle export (``pipeline.export.export_particles``)."""
    from plyfile import PlyData

    ply = PlyData.read(str(path))
    v = ply["vertex"].data
    names = next((c.split()[1:] for c in ply.comments if c.startswith("kinds ")), None)
    if names is None:
        from .export import PARTICLE_KINDS

        names = list(PARTICLE_KINDS)
    positions = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32)
    return positions, np.asarray(v["kind"], np.int64), names


def camera_poses(path: str | Path) -> list[dict]:
    """The cameras of one exported frame (``pipeline.export.export_cameras``) as viser frustums: per camera
    ``name``, vertical ``fov`` [rad], ``aspect``, and the camera-to-world pose ``wxyz`` / ``position`` [m]
    (OpenCV axes: x right, y down, z forward, as ``render.Camera`` and viser use)."""
    from scipy.spatial.transform import Rotation

    out = []
    for cam in json.loads(Path(path).read_text())["cameras"]:
        w2c = np.asarray(cam["world_to_camera"], np.float64)
        rotation = w2c[:3, :3].T  # camera axes in the world
        position = -rotation @ w2c[:3, 3]
        x, y, z, w = Rotation.from_matrix(rotation).as_quat()
        out.append({"name": cam["name"], "fov": 2.0 * math.atan(0.5 * cam["height"] / cam["fy"]),
                    "aspect": cam["width"] / cam["height"], "wxyz": np.array([w, x, y, z]), "position": position})
    return out


def viser_missing() -> str | None:
    """None when viser imports, else how to install it."""
    try:
        import viser  # noqa: F401
    except ImportError:
        return "the viewer needs viser: pip install -e '.[viewer]'"
    return None


class RunViewer:
    """Serves a run's exported frames in the browser (``http://HOST:PORT``) until ``close()``.

    GUI: ``frame`` (a slider over the exported frames), ``play`` and ``speed`` (x real time), and toggles for
    the Gaussians, each particle kind, the cameras and the ground. Frames are read when first shown and kept
    (``cache_frames`` of them).
    """

    def __init__(self, run: RunExport, host: str = "127.0.0.1", port: int = 8080, cache_frames: int = 64) -> None:
        import viser

        self.run = run
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.url = f"http://{host}:{self.server.get_port()}"
        self._cache: OrderedDict[int, dict] = OrderedDict()
        self._cache_frames = cache_frames
        self._lock = threading.Lock()
        self._stop = threading.Event()
        gui, scene = self.server.gui, self.server.scene
        f = run.frames
        self.frame = gui.add_slider("frame", min=f[0], max=max(f[-1], f[0] + run.frame_step), step=run.frame_step,
                                    initial_value=f[0])
        self.play = gui.add_checkbox("play", initial_value=False)
        self.speed = gui.add_slider("speed (x real time)", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        with gui.add_folder("show"):
            self.show_splats = gui.add_checkbox("Gaussians", initial_value=True)
            kinds = self._kind_names()
            self.show_kind = {k: gui.add_checkbox("bones" if k == "bone" else f"particles: {k}", initial_value=False)
                              for k in kinds}
            self.show_cameras = gui.add_checkbox("cameras", initial_value=bool(run.cameras))
            self.show_ground = gui.add_checkbox("ground", initial_value=run.ground)
        self.ground = scene.add_grid("/ground", width=8.0, height=8.0, plane="xz", cell_size=0.5, section_size=1.0,
                                     visible=run.ground)
        self.frame_label = gui.add_markdown(self._label(f[0]))
        self.frame.on_update(lambda _: self.show(self.frame.value))
        for toggle in [self.show_splats, self.show_cameras, self.show_ground, *self.show_kind.values()]:
            toggle.on_update(lambda _: self.show(self.frame.value))
        self._frame_initial_view()
        self.show(f[0])
        self._player = threading.Thread(target=self._play_loop, name="viewer-play", daemon=True)
        self._player.start()

    def _kind_names(self) -> list[str]:
        if not self.run.particles:
            return []
        return particle_arrays(self.run.particles[min(self.run.particles)])[2]

    def _label(self, frame: int) -> str:
        return f"frame **{frame}** of {self.run.frames[-1]}, t = {frame * self.run.frame_dt_s:.3f} s"

    def _nearest(self, frame: float) -> int:
        frames = np.asarray(self.run.frames)
        return int(frames[np.argmin(np.abs(frames - frame))])

    def _load(self, frame: int) -> dict:
        if frame in self._cache:
            self._cache.move_to_end(frame)
            return self._cache[frame]
        data = {"splats": {name: splat_arrays(by_frame[frame]) for name, by_frame in self.run.splats.items()
                           if frame in by_frame}}
        if frame in self.run.particles:
            data["particles"] = particle_arrays(self.run.particles[frame])
        if frame in self.run.cameras:
            data["cameras"] = camera_poses(self.run.cameras[frame])
        self._cache[frame] = data
        while len(self._cache) > self._cache_frames:
            self._cache.popitem(last=False)
        return data

    def _frame_initial_view(self) -> None:
        """Start the browser's view where the run's first camera was, else in front of the first frame's bodies."""
        first = self._load(self.run.frames[0])
        if first.get("cameras"):
            cam = first["cameras"][0]
            forward = _rotate(cam["wxyz"], np.array([0.0, 0.0, 1.0]))
            # a step behind the run's camera, so its frustum is in view too
            self.server.initial_camera.position = tuple(cam["position"] - 1.5 * forward + np.array([0.0, 0.3, 0.0]))
            self.server.initial_camera.look_at = tuple(cam["position"] + 2.0 * forward)
            self.server.initial_camera.up = (0.0, 1.0, 0.0)
            return
        points = [s["centers"] for s in first["splats"].values()] or ([first["particles"][0]] if "particles" in first else [])
        if points:
            p = np.concatenate(points)
            lo, hi = p.min(0), p.max(0)
            centre, size = 0.5 * (lo + hi), float(np.max(hi - lo))
            self.server.initial_camera.look_at = tuple(centre)
            self.server.initial_camera.position = tuple(centre + np.array([0.0, 0.2 * size, 2.0 * size + 1.0]))
            self.server.initial_camera.up = (0.0, 1.0, 0.0)

    def show(self, frame: float) -> None:
        """Draw ``frame`` (the nearest exported one) with the current toggles."""
        frame = self._nearest(frame)
        with self._lock:
            data = self._load(frame)
            scene = self.server.scene
            for name, s in data["splats"].items():
                scene.add_gaussian_splats(f"/gaussians/{name}", visible=self.show_splats.value, **s)
            if "particles" in data:
                positions, kinds, names = data["particles"]
                for i, kind in enumerate(names):
                    pts = positions[kinds == i]
                    if len(pts):
                        scene.add_point_cloud(f"/particles/{kind}", pts, KIND_COLORS.get(kind, (0, 0, 0)),
                                              point_size=0.012 if kind == "bone" else 0.008, point_shape="circle",
                                              visible=self.show_kind[kind].value)
            for cam in data.get("cameras", []):
                scene.add_camera_frustum(f"/cameras/{cam['name']}", fov=cam["fov"], aspect=cam["aspect"], scale=0.2,
                                         thickness=2.0, thickness_units="screen",
                                         wxyz=cam["wxyz"], position=cam["position"], color=(40, 40, 40),
                                         visible=self.show_cameras.value)
            self.ground.visible = self.show_ground.value
            self.frame_label.content = self._label(frame)

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            if not self.play.value:
                time.sleep(0.05)
                continue
            t0 = time.perf_counter()
            frames = self.run.frames
            i = frames.index(self._nearest(self.frame.value))
            self.frame.value = frames[(i + 1) % len(frames)]  # its on_update draws it
            gap = (frames[(i + 1) % len(frames)] - frames[i]) if i + 1 < len(frames) else self.run.frame_step
            wait = gap * self.run.frame_dt_s / max(float(self.speed.value), 1e-3) - (time.perf_counter() - t0)
            self._stop.wait(max(wait, 0.0))

    def close(self) -> None:
        self._stop.set()
        self._player.join(2.0)
        self.server.stop()


def _rotate(wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = wxyz
    return Rotation.from_quat([x, y, z, w]).apply(v)
