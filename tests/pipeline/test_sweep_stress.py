"""Run time vs error sweeps and the stability stress test: grid parsing, Pareto logic, the classifier,
a real tiny sweep and ``scripts/stress_test.py --quick`` itself."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main_sweep
from pipeline.config import ConfigError
from pipeline.stress import (
    BASELINE,
    ENVELOPE,
    StressCase,
    case_overrides,
    classify,
    envelope_failures,
    full_cases,
    heatmap_grid,
    in_envelope,
    quick_cases,
    speed_bound,
    write_heatmap,
)
from pipeline.sweep import ALIASES, cheapest_within, expand_grid, pareto_front, parse_grid, run_sweep

REPO = Path(__file__).resolve().parents[2]

# ------------------------------------------------------------------------------------ grid parsing


def test_parse_grid_resolves_aliases_and_parses_values():
    grid = parse_grid(["dx=0.02,0.015,0.01", "substep_safety=0.2,0.4", "alpha=0,0.1", "sim.substeps=auto,4",
                       "material.youngs_modulus_pa=1e5,2.0e4", "objects.0.position_m=[0,1,0],[1,1,0]"])
    assert list(grid) == ["sim.dx_m", "sim.wave_safety", "sim.pose_recovery_alpha", "sim.substeps",
                          "material.youngs_modulus_pa", "objects.0.position_m"]
    assert grid["sim.dx_m"] == [0.02, 0.015, 0.01] and grid["sim.wave_safety"] == [0.2, 0.4]
    assert grid["sim.substeps"] == ["auto", 4]
    assert grid["material.youngs_modulus_pa"] == [1.0e5, 2.0e4]  # "1e5" is a string to YAML 1.1
    assert grid["objects.0.position_m"] == [[0, 1, 0], [1, 1, 0]]
    assert ALIASES["substep_safety"] == "sim.wave_safety" and ALIASES["cfl"] == "sim.cfl"


@pytest.mark.parametrize("specs, match", [
    (["dx"], r"--grid 'dx': must look like KEY=V1,V2"),
    (["=0.1,0.2"], r"the key is empty"),
    (["dx=0.1,,0.2"], r"--grid 'dx=0.1,,0.2': empty value"),
    (["dx="], r"empty value"),
    (["dx=0.1", "sim.dx_m=0.2"], r"sim.dx_m is already swept \(as 'dx'\)"),
    (["cfl=0.5,0.5"], r"a value is repeated"),
])
def test_parse_grid_errors_name_the_spec(specs, match):
    with pytest.raises(ValueError, match=match):
        parse_grid(specs)


def test_expand_grid_is_the_cartesian_product_last_key_fastest():
    settings = expand_grid({"a": [1, 2, 3], "b": ["x", "y"]})
    assert settings == [{"a": 1, "b": "x"}, {"a": 1, "b": "y"}, {"a": 2, "b": "x"}, {"a": 2, "b": "y"},
                        {"a": 3, "b": "x"}, {"a": 3, "b": "y"}]
    assert expand_grid({}) == [{}]


def test_sweep_reports_unknown_keys_and_bad_values_through_the_config_before_running(tmp_path):
    with pytest.raises(ConfigError, match=r"sim.bogus: unknown key; allowed keys are .*dx_m"):
        run_sweep(None, parse_grid(["sim.bogus=1,2"]), tmp_path, progress=False)
    with pytest.raises(ConfigError, match=r"invalid settings:") as info:  # every problem, each once
        run_sweep(None, parse_grid(["dx=0.05,-0.1", "substep_safety=0.4,0"]), tmp_path, progress=False)
    lines = str(info.value).splitlines()[1:]
    assert sorted(ln.strip() for ln in lines) == ["sim.dx_m: must be > 0, got -0.1", "sim.wave_safety: must be > 0, got 0.0"]
    assert not (tmp_path / "runs").exists()  # nothing ran


def test_cli_sweep_rejects_a_bad_grid_spec(capsys):
    assert main_sweep(["--grid", "dx"]) == 2
    assert "must look like KEY=V1,V2" in capsys.readouterr().err


# --------------------------------------------------------------------------------- Pareto, cheapest


def test_pareto_front_on_known_points():
    costs = [1.0, 2.0, 3.0, 4.0, 2.0, math.nan, 5.0]
    errors = [5.0, 3.0, 4.0, 1.0, 3.0, 0.0, 1.0]
    # (3, 4) is dominated by (2, 3); (5, 1) by (4, 1); the NaN point is left out; equal points both stay
    assert pareto_front(costs, errors) == [0, 1, 4, 3]
    assert pareto_front([1.0], [1.0]) == [0] and pareto_front([], []) == []
    # a straight trade-off: every point is on the front
    c = np.linspace(1, 10, 10)
    assert pareto_front(c, 1.0 / c) == list(range(10))
    with pytest.raises(ValueError, match="same length"):
        pareto_front([1.0], [1.0, 2.0])


def test_cheapest_within_picks_the_lowest_cost_meeting_the_bound():
    costs = [1.0, 2.0, 3.0, 4.0, 2.0]
    errors = [5.0, 3.0, 4.0, 1.0, 2.5]
    assert cheapest_within(costs, errors, 3.5) == 4  # cost 2 twice: the lower error wins
    assert cheapest_within(costs, errors, 5.0) == 0
    assert cheapest_within(costs, errors, 1.0) == 3  # the bound is inclusive
    assert cheapest_within(costs, errors, 0.5) is None
    assert cheapest_within([math.nan, 2.0], [0.0, 0.1], 1.0) == 1
    with pytest.raises(ValueError, match="same length"):
        cheapest_within([1.0], [], 1.0)


# -------------------------------------------------------------------------------- a real tiny sweep

TINY = ["avatar.num_gaussians=1000", "objects=[]", "sim.device=cpu"]


def test_tiny_sweep_writes_finite_numbers_and_finer_dx_has_more_particles(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # the plot is optional: without it the CSV still comes
    out = tmp_path / "sweep"
    argv = ["--grid", "dx=0.07,0.05"] + [a for s in TINY for a in ("--set", s)] + [
        "--frames", "2", "--max-error", "1.0", "--out", str(out), "--no-cache"]
    assert main_sweep(argv) == 0
    printed = capsys.readouterr().out
    assert "cheapest within 1 m: sim.dx_m=" in printed and "sweep.png skipped" in printed
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [float(r["sim.dx_m"]) for r in rows] == [0.07, 0.05]
    for r in rows:
        assert r["status"] == "ok" and int(r["eval_frame"]) == 2 and int(r["substeps"]) >= 2
        for k in ("mean_m", "rmse_m", "pck_2cm", "sim_s", "ms_per_substep"):
            assert math.isfinite(float(r[k])), (k, r)
        assert 0.0 <= float(r["pck_2cm"]) <= 1.0 and float(r["rmse_m"]) >= float(r["mean_m"]) >= 0.0
    assert int(rows[1]["particles"]) > int(rows[0]["particles"])
    data = json.loads((out / "sweep.json").read_text())
    assert data["cheapest"] == int(np.argmin([float(r["sim_s"]) for r in rows])) and data["grid"] == {"sim.dx_m": [0.07, 0.05]} and data["rows"][1]["particles"]
    assert set(data["pareto"]) <= {0, 1} and data["pareto"]
    assert not (out / "sweep.png").exists()
    assert (out / "runs" / "001" / "metrics.json").is_file()


def test_sweep_plot_when_matplotlib_is_installed(tmp_path):
    pytest.importorskip("matplotlib", reason="the optional 'plots' extra (matplotlib) is not installed")
    from pipeline.sweep import SweepResult, write_sweep

    rows = [{"sim.dx_m": dx, "status": "ok", "eval_frame": 2, "mean_m": e, "rmse_m": e, "pck_2cm": 1.0, "sim_s": t,
             "ms_per_substep": 1.0, "substeps": 10, "particles": 100, "run_dir": ""}
            for dx, e, t in ((0.04, 0.01, 1.0), (0.03, 0.005, 2.0), (0.02, 0.006, 3.0))]
    result = SweepResult("x.yaml", {"sim.dx_m": [0.04, 0.03, 0.02]}, [], rows, pareto_front([1, 2, 3], [0.01, 0.005, 0.006]),
                         max_error=0.008, cheapest=1)
    paths = write_sweep(result, tmp_path)
    assert tmp_path / "sweep.png" in paths and (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert result.plot_skipped is None


# ----------------------------------------------------------------------------------- the classifier


def _metrics(speeds=(5.0, 3.0), escaped=0, mean=0.01):
    return {"per_frame": [{"frame": 6, "mean_m": mean, "rmse_m": mean, "pck_1cm": 0.5, "pck_2cm": 1.0, "pck_3cm": 1.0}],
            "objects": [{"name": "ball", "com_m": [[0, 1, 0]] * len(speeds), "speed_mps": list(speeds)}],
            "scene": {"escaped_particle_updates": escaped}}


def test_classify_on_synthetic_metrics():
    bound = speed_bound(5.0)
    assert bound == 25.0 and speed_bound(0.0) == 10.0
    assert classify(_metrics(), None, bound) == ("stable", "")
    assert classify(_metrics(escaped=12), None, bound)[0] == "escaped"
    status, detail = classify(_metrics(speeds=(5.0, 30.0), escaped=12), None, bound)  # explosion before escape
    assert status == "exploded" and "30 m/s > bound 25 m/s" in detail
    assert classify(_metrics(mean=math.nan), None, bound)[0] == "nan"
    assert classify(_metrics(speeds=(5.0, math.inf)), None, bound)[0] == "nan"
    # the solver's own errors (sim/solver.py SimulationError wording)
    nan_msg = "frame 3: particle 7 (label 'head') has a non-finite deformation gradient F after substep 2 of 9"
    assert classify(None, nan_msg, bound) == ("nan", nan_msg)
    fast = "frame 1: particle 0 (label 'head') has a speed above max_speed_mps=25 m/s (fastest such particle 394.9 m/s)"
    assert classify(None, RuntimeError(fast), bound)[0] == "exploded"
    assert classify(None, "frame 0: 2400 substeps needed ... exceeds max_substeps=2000", bound)[0] == "error"
    with pytest.raises(ValueError, match="give the run's metrics or the error"):
        classify(None, None, bound)


def test_cases_envelope_and_overrides():
    assert in_envelope(BASELINE)
    assert not in_envelope({**BASELINE, "substeps": 1})  # fixed substeps are outside the envelope
    lo, hi = ENVELOPE["youngs_modulus_pa"]
    assert in_envelope({**BASELINE, "youngs_modulus_pa": hi}) and not in_envelope({**BASELINE, "youngs_modulus_pa": hi * 10})
    assert not in_envelope({**BASELINE, "wave_safety": ENVELOPE["wave_safety"][1] * 1.5})
    ov = case_overrides(StressCase("c", "g", {"speed_mps": 20.0, "youngs_modulus_pa": 1.0e7}))
    assert "objects.0.velocity_mps=[0.0,0.0,-20.0]" in ov and "sim.max_speed_mps=70.0" in ov
    assert "material.youngs_modulus_pa=10000000.0" in ov and 'sim.substeps="auto"' in ov
    with pytest.raises(ValueError, match=r"stress case 'c': unknown parameters \['bogus'\]"):
        StressCase("c", "g", {"bogus": 1}).values()
    quick, full = quick_cases(), full_cases()
    assert 4 <= len(quick) <= 10 and any(not in_envelope(c.values()) for c in quick)
    assert len({c.name for c in full}) == len(full)  # unique names (run folders)
    Es = {c.values()["youngs_modulus_pa"] for c in full if c.group == "E x speed"}
    assert min(Es) == 1.0e2 and max(Es) == 1.0e7


def test_heatmap_without_matplotlib_draws_numpy_cells(tmp_path, monkeypatch):
    import imageio.v3 as iio

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    rows = [{**BASELINE, "youngs_modulus_pa": E, "speed_mps": v, "status": s}
            for E, v, s in ((1e2, 0.0, "stable"), (1e2, 5.0, "escaped"), (1e7, 5.0, "exploded"))]
    rows.append({**BASELINE, "wave_safety": 2.0, "status": "nan"})  # not on the grid (safety differs)
    Es, vs, cells = heatmap_grid(rows)
    assert Es == [1e2, 1e7] and vs == [0.0, 5.0] and cells == [["stable", "escaped"], ["", "exploded"]]
    img = iio.imread(write_heatmap(rows, tmp_path / "h.png"))
    assert img.shape[:2] == (80, 80)
    assert tuple(img[20, 20, :3]) == (76, 175, 79) and tuple(img[60, 60, :3]) == (244, 124, 0)


# ------------------------------------------------------------------------------------ stress runs


def test_stress_quick_command(tmp_path):
    """``stress_test.py --quick`` as CI runs it (~40 s on the 2-core CPU): every case inside the envelope
    is stable, and the forced case outside it (E = 1e7 Pa, one substep per frame: dt = 84 dx / c, c the
    elastic wave speed) is caught as unstable. The scenes are prepared first (``--prepare-only``) and the
    map then runs from that cache with the body model unimportable, as on a GPU machine without Anny."""
    script, cache = str(REPO / "scripts" / "stress_test.py"), tmp_path / "cache"
    proc = subprocess.run([sys.executable, script, "--quick", "--prepare-only"], capture_output=True, text=True)
    assert proc.returncode == 2 and "--prepare-only needs --cache-dir" in proc.stderr, proc.stderr[-2000:]
    blocked = tmp_path / "a_file"
    blocked.write_text("")
    proc = subprocess.run([sys.executable, script, "--quick", "--prepare-only", "--cache-dir", str(blocked / "cache")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and f"--cache-dir {blocked / 'cache'}: cannot create it" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, script, "--quick", "--prepare-only", "--cache-dir", str(cache), "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # five cases, five scenes: each differs from the others in the avatar's material or the ball's speed
    assert f"prepared 5 scene(s) for 5 case(s) in {cache}" in proc.stdout and len(list(cache.glob("*.npz"))) == 5
    without_anny = ("import sys; sys.modules['anny'] = None; from pipeline.cli import main_stress; "
                    "sys.exit(main_stress(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", without_anny, "--quick", "--device", "cpu", "--cache-dir", str(cache),
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=900, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "every case inside the stable envelope is stable" in proc.stdout
    hits = [json.loads(p.read_text())["timing"]["scene_cache_hit"] for p in sorted(tmp_path.glob("runs/*/metrics.json"))]
    assert hits == [True] * len(quick_cases()), hits
    rows = {r["case"]: r for r in csv.DictReader((tmp_path / "stress.csv").open())}
    assert list(rows) == [c.name for c in quick_cases()]
    inside = [r for r in rows.values() if r["in_envelope"] == "True"]
    assert len(inside) >= 4 and all(r["status"] == "stable" and r["escaped_updates"] == "0" for r in inside), inside
    base = rows["baseline"]
    assert int(base["max_substeps_per_frame"]) >= 10 and math.isfinite(float(base["mean_m"]))
    forced = rows["E1e+07_substeps1"]
    assert forced["in_envelope"] == "False" and forced["status"] in ("exploded", "nan"), forced
    assert "speed above max_speed_mps" in forced["detail"] or "non-finite" in forced["detail"]
    table = (tmp_path / "stress.md").read_text()
    assert "every case inside the envelope is stable" in table and "| baseline |" in table
    assert (tmp_path / "stress_heatmap.png").read_bytes()[:4] == b"\x89PNG"
    assert envelope_failures([{"in_envelope": True, "status": forced["status"]}]) != []
