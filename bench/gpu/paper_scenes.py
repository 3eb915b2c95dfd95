"""Issue 13's paper scenes at full size: prepare their scenes here, run them on the GPU, print each claim.

    python bench/gpu/paper_scenes.py prepare CACHE              # here (Anny needed): fills the scene cache
    python bench/gpu/paper_scenes.py run CACHE --out DIR        # on the GPU machine (no body model there)
    python bench/gpu/paper_scenes.py claims DIR                 # the claims of finished runs (also after run)

Full size = each config as shipped (its Gaussians, grid, frames), rendering off (no ffmpeg on the GPU machine;
the claims come from metrics.json). The claims and their thresholds are the reduced-size tests' (tests/pipeline/
test_paper_scenes.py, test_avatar_scenes.py, test_object_scenes.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

#: (run name, config, overrides)
SCENES = [
    ("kick_0.5kg", "kick_masses", ["objects.0.mass_kg=0.5"]),
    ("kick_1.5kg", "kick_masses", ["objects.0.mass_kg=1.5"]),
    ("kick_8kg", "kick_masses", ["objects.0.mass_kg=8.0"]),
    ("avatar_push", "avatar_push", []),
    ("avatar_strike", "avatar_strike", []),
    ("high_five", "high_five", []),
    ("soft_belly_jump_att0", "soft_belly_jump", ["material.regions.belly.kinematic_attenuation=0"]),
    ("soft_belly_jump_att0.5", "soft_belly_jump", ["material.regions.belly.kinematic_attenuation=0.5"]),
    ("materials", "materials", []),
    ("thrown_objects", "thrown_objects", []),
    ("many_objects", "many_objects", []),
]


def _config(name: str, overrides, device: str | None = None):
    from pipeline.config import load_config

    extra = [f"sim.device={device}"] if device else []
    return load_config(REPO / "configs" / f"{name}.yaml", list(overrides) + ["render.enabled=false", *extra])


def prepare(cache: Path) -> None:
    from pipeline.cache import prepare_scene_cached

    for run_name, name, overrides in SCENES:
        t0 = time.perf_counter()
        scene, hit = prepare_scene_cached(_config(name, overrides), cache)
        print(f"{run_name}: {len(scene.particles)} particles, {'cached' if hit else 'prepared'} in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)


def run_all(cache: Path, out: Path, device: str, only: list[str] | None) -> None:
    from pipeline.run import run

    for run_name, name, overrides in SCENES:
        if only and run_name not in only:
            continue
        t0 = time.perf_counter()
        try:
            m = run(_config(name, overrides, device), out / run_name, render=False, progress=False, cache_dir=cache).metrics
            t = m["timing"]
            print(f"{run_name}: {m['scene']['particles']} particles, {t['substeps']} substeps, sim {t['sim_s']:.1f} s, "
                  f"{t['ms_per_substep']:.3f} ms/substep, wall {time.perf_counter() - t0:.1f} s", flush=True)
        except Exception as e:  # keep the other scenes running
            print(f"{run_name}: FAILED {type(e).__name__}: {str(e)[:400]}", flush=True)


def _metrics(out: Path, run_name: str) -> dict | None:
    p = out / run_name / "metrics.json"
    return json.loads(p.read_text()) if p.is_file() else None


def _exchange(avatars) -> dict:
    per = [np.array(a["contact_impulse_Ns"]) for a in avatars]
    tot = [np.array(a["contact_impulse_total_Ns"]) for a in avatars]
    j = max(np.linalg.norm(tot[0]), np.linalg.norm(tot[1]))
    peak = np.linalg.norm(per[1], axis=1).max()
    return {"J_Ns": [round(float(x), 2) for x in tot[1]], "imbalance_total": float(np.linalg.norm(tot[0] + tot[1]) / j),
            "imbalance_worst_frame": float(np.linalg.norm(per[0] + per[1], axis=1).max() / peak)}


def claims(out: Path) -> dict:
    """Each scene's claim numbers and whether the reduced-size test's thresholds hold at full size (a scene
    whose numbers cannot be read gets its error instead, and the others are still reported)."""
    res: dict = {}
    for name, claim in _CLAIMS.items():
        try:
            value = claim(out)
        except Exception as e:  # noqa: BLE001
            value = {"error": f"{type(e).__name__}: {e}"}
        if value is not None:
            res[name] = value
    return res


def _kick_masses(out):
    kicks = [(r, _metrics(out, r)) for r in ("kick_0.5kg", "kick_1.5kg", "kick_8kg")]
    if all(m for _, m in kicks):
        speeds = [max(m["objects"][0]["speed_mps"]) for _, m in kicks]
        peaks = [max(m["avatars"][0]["regions"]["right_leg"]["mean_distance_m_per_frame"]) for _, m in kicks]
        finals = [m["per_frame"][-1]["mean_m"] for _, m in kicks]
        slips = [m["avatars"][0]["max_foot_slip_m"] for _, m in kicks]
        return {"ball_max_speed_mps": speeds, "leg_peak_m": peaks, "final_mean_m": finals, "max_foot_slip_m": slips,
                "ok": speeds[0] > speeds[1] > speeds[2] and peaks[0] < peaks[1] < peaks[2] and max(slips) <= 0.01}
    return None


def _struck(name: str, min_peak_m: float):
    def claim(out):
        m = _metrics(out, name)
        if not m:
            return None
        r = np.array(m["avatars"][1]["root_offset_m"])
        ex = _exchange(m["avatars"])
        k = int(r.argmax())
        return {"root_peak_m": float(r[k]), "peak_frame": k, "root_final_m": float(r[-1]),
                "root_before_contact_m": float(r[:12].max()), **ex,
                "ok": bool(r[k] >= min_peak_m and r[-1] <= r[k] / 3 and ex["imbalance_total"] <= 0.05)}
    return claim


def _high_five(out):
    m = _metrics(out, "high_five")
    if not m:
        return None
    a = m["avatars"][0]
    gap, sep = np.array(a["hand_gap_m"]), np.array(a["hand_separation_m"])
    return {"min_hand_gap_m": float(gap.min()), "min_separation_m": float(sep.min()),
            "min_target_gap_m": float(np.min(a["hand_gap_target_m"])), **_exchange(m["avatars"]),
            "ok": bool(gap.min() >= 0 and sep.min() > 0)}


def _soft_belly_jump(out):
    jig = [_metrics(out, r) for r in ("soft_belly_jump_att0", "soft_belly_jump_att0.5")]
    if not all(jig):
        return None
    j = [x["avatars"][0]["regions"]["belly"]["jiggle"] for x in jig]
    return {"amplitude_m": [x["amplitude_m"] for x in j], "decay_s": [x["decay_s"] for x in j],
            "ok": bool(j[1]["amplitude_m"] > 3 * j[0]["amplitude_m"] and j[1]["decay_s"] > j[0]["decay_s"] + 0.1)}


def _materials(out):
    m = _metrics(out, "materials")
    if not m:
        return None
    reg = m["avatars"][0]["regions"]
    strain = {n: max(reg[n]["mean_strain_per_frame"]) for n in reg if reg[n].get("mean_strain_per_frame")}
    compliant = [strain[n] for n in ("shirt", "shorts", "hair") if n in strain]
    body = [strain[n] for n in ("torso", "head", "left_arm", "right_arm", "left_leg", "right_leg") if n in strain]
    return {"max_mean_strain": strain, "ok": bool(compliant and body and min(compliant) > max(body))}


def _thrown_objects(out):
    m = _metrics(out, "thrown_objects")
    if not m:
        return None
    strain = {o["name"]: o["max_volumetric_strain_p90"] for o in m["objects"]}
    v = list(strain.values())
    return {"max_volumetric_strain_p90": strain, "ok": all(a > b for a, b in zip(v, v[1:]))}


def _many_objects(out):
    m = _metrics(out, "many_objects")
    if not m:
        return None
    moved = {o["name"]: float(np.linalg.norm(np.subtract(o["com_m"][-1], o["com_m"][0]))) for o in m["objects"]}
    return {"moved_m": moved, "max_mean_m": max(m["avatars"][0]["mean_m"]),
            "ok": bool(moved.get("box_in_path", 0) > 0.05 and max(m["avatars"][0]["mean_m"]) < 0.03)}


_CLAIMS = {"kick_masses": _kick_masses, "avatar_push": _struck("avatar_push", 0.03),
           "avatar_strike": _struck("avatar_strike", 0.03), "high_five": _high_five,
           "soft_belly_jump": _soft_belly_jump, "materials": _materials, "thrown_objects": _thrown_objects,
           "many_objects": _many_objects}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["prepare", "run", "claims"])
    p.add_argument("path", help="the scene cache (prepare, run) or the runs' folder (claims)")
    p.add_argument("--out", default=None)
    p.add_argument("--device", default="cuda")
    p.add_argument("--only", default=None, help="comma-separated run names")
    a = p.parse_args()
    if a.mode == "prepare":
        prepare(Path(a.path))
        return 0
    out = Path(a.out or a.path)
    if a.mode == "run":
        import warp as wp

        wp.config.quiet = True
        run_all(Path(a.path), out, a.device, a.only.split(",") if a.only else None)
    c = claims(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "claims.json").write_text(json.dumps(c, indent=1))
    print(json.dumps(c, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
