"""Prepared-scene cache: one ``.npz`` per set of inputs that shape the scene.

The key hashes the config values that ``prepare_scene`` reads (avatar, motion, objects, material and
the scene-shaping ``sim`` keys), the bytes of any input file they name (avatar folder, motion clip,
bone-mesh folder or ``.glb``, ``objects[i].path``), and the source of the code that builds scenes
(``gaussians/`` and ``pipeline/scene.py``), so an edit to either invalidates it. Solver-only settings (method,
substeps, recovery gains, an avatar's pose servo, device, ...) do not change the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

from .config import AVATAR_SERVO_KEYS, SCENE_KEYS, Config

__all__ = ["SCENE_KEYS", "scene_cache_key", "scene_cache_path", "prepare_scene_cached"]

log = logging.getLogger(__name__)

_REPO = Path(__file__).resolve().parents[1]


def _file_digest(path: str | None) -> str | None:
    if not path:
        return None
    p = Path(path)
    if p.is_file():
        return hashlib.sha256(p.read_bytes()).hexdigest()
    if p.is_dir():
        h = hashlib.sha256()
        for f in sorted(q for q in p.rglob("*") if q.is_file()):
            h.update(f.name.encode())
            h.update(f.read_bytes())
        return h.hexdigest()
    return None


def _code_digest() -> str:
    h = hashlib.sha256()
    scene_code = ("scene.py", "scene_build.py", "region_materials.py", "fit_template.py")
    for f in sorted((_REPO / "gaussians").rglob("*.py")) + [_REPO / "pipeline" / name for name in scene_code]:
        h.update(f.read_bytes())
    return h.hexdigest()


def _without(d: dict, keys) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


def scene_cache_key(cfg: Config) -> str:
    """A 16-hex-digit key of everything that shapes ``prepare_scene(cfg)``."""
    payload = {
        "avatars": [[_without(dataclasses.asdict(a), AVATAR_SERVO_KEYS), dataclasses.asdict(m)] for a, m in cfg.avatar_entries()],
        "objects": [dataclasses.asdict(o) for o in cfg.objects], "material": dataclasses.asdict(cfg.material),
        "sim": {k: getattr(cfg.sim, k) for k in SCENE_KEYS},
        "files": [[_file_digest(p) for p in (a.path, m.path, a.bone_meshes, a.template, a.model_path)]
                  for a, m in cfg.avatar_entries()],
        "object_files": [_file_digest(o.path) for o in cfg.objects],  # ply objects' files
        "code": _code_digest(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


def scene_cache_path(cache_dir: str | Path, key: str) -> Path:
    """The cache entry of the scene with key ``key`` (``scene_cache_key``): ``cache_dir/scene-<key>.npz``."""
    return Path(cache_dir) / f"scene-{key}.npz"


def prepare_scene_cached(cfg: Config, cache_dir: str | Path | None):
    """``(scene, hit)``: the scene from ``cache_dir/scene-<key>.npz`` when present, else prepared and saved.

    ``cache_dir=None`` disables the cache.
    """
    from .scene import load_scene, save_scene
    from .scene_build import prepare_scene

    if cache_dir is None:
        return prepare_scene(cfg), False
    path = scene_cache_path(cache_dir, scene_cache_key(cfg))
    if path.is_file():
        try:
            scene = load_scene(path)
            log.info("scene cache hit: %s (preparation skipped)", path)
            return scene, True
        except (OSError, ValueError, KeyError) as e:  # a corrupt or outdated entry: rebuild it
            log.warning("scene cache entry %s unreadable (%s); preparing again", path, e)
    scene = prepare_scene(cfg, cache_dir)
    save_scene(path, scene)
    log.info("scene cached: %s", path)
    return scene, False
