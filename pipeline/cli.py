"""Command-line entry points (the scripts in ``scripts/`` only call these)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

__all__ = ["main_simulate", "main_benchmark", "main_evaluate", "main_sweep", "main_stress", "main_fit_template", "main_render_ply",
           "main_gallery", "main_run_many", "main_view"]

REPO = Path(__file__).resolve().parents[1]


def _add_logging_flags(parser: argparse.ArgumentParser) -> None:
    """``-v``, ``--quiet`` and ``--log-file``, the same on every command (``_setup_logging`` reads them)."""
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, only warnings and errors on stderr")
    parser.add_argument("--log-file", default=None, metavar="PATH",
                        help="also write the full log (info, or debug with -v) to PATH, appended")


def _setup_logging(verbose: bool, quiet: bool = False, log_file: str | None = None,
                   default_level: int = logging.INFO) -> None:
    """Log to stderr (at ``default_level``, debug with ``verbose``, warnings only with ``quiet``) and, with
    ``log_file``, everything from info (debug with ``verbose``) to that file too."""
    level = logging.DEBUG if verbose else logging.INFO
    stderr_level = logging.WARNING if quiet else (logging.DEBUG if verbose else default_level)
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")
    handlers = [logging.StreamHandler()]
    handlers[0].setLevel(stderr_level)
    if log_file:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_file))
        handlers[-1].setLevel(level)
    for h in handlers:
        h.setFormatter(fmt)
    logging.basicConfig(level=level, handlers=handlers, force=True)


def _setup_warp() -> None:
    os.environ.setdefault("WARP_CACHE_PATH", str(REPO / ".cache" / "warp"))
    import warp as wp

    wp.config.quiet = True


def main_simulate(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="simulate_and_render.py",
        description="Simulate a physically interactive Gaussian avatar scene; write video.mp4, metrics.json, "
                    "config.resolved.yaml.")
    parser.add_argument("config", nargs="?", default=None, help="YAML config (default: configs/default.yaml)")
    parser.add_argument("--out", default=None, help="output folder (default: outputs/<config name>/)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="override a config value (YAML-parsed), e.g. --set sim.frames=10; repeatable")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="overrides sim.device")
    parser.add_argument("--no-render", action="store_true", help="simulate and evaluate only")
    parser.add_argument("--no-cache", action="store_true", help="prepare the scene even if outputs/cache holds it")
    parser.add_argument("--resume", action="store_true",
                        help="continue a killed or interrupted run into the same --out from its last checkpoint "
                             "(sim.checkpoint_every_frames)")
    parser.add_argument("--debug", action="store_true", help="on an input error, show the traceback too")
    parser.add_argument("--export-ply", action="store_true",
                        help="write every frame's Gaussians as 3DGS PLYs into OUT/ply/<avatar>/ (render.export_ply)")
    parser.add_argument("--export-particles", action="store_true",
                        help="write every frame's simulation particles (kind, label, velocity, stress norm) as "
                             "point-cloud PLYs into OUT/particles/ (render.export_particles)")
    parser.add_argument("--dry-run", action="store_true",
                        help="prepare the scene, print particles, grid, substeps, memory and an estimated time "
                             "(from a short timed probe), write nothing, exit")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file)
    _setup_warp()
    from .checkpoint import stop_on_signals

    stop_on_signals()  # Ctrl-C and SIGTERM stop cleanly, keeping the last checkpoint

    from .config import ConfigError, load_config
    from .run import run

    overrides = list(args.overrides)
    if args.device is not None:
        overrides.append(f"sim.device={args.device}")
    if args.export_ply:
        overrides.append("render.export_ply.every=1")
    if args.export_particles:
        overrides.append("render.export_particles=1")
    try:
        cfg = load_config(args.config, overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else REPO / "outputs" / cfg.name
    cache_dir = None if args.no_cache else REPO / "outputs" / "cache"
    if args.dry_run:
        from .dry_run import dry_run, format_dry_run

        try:
            print(format_dry_run(dry_run(cfg, cache_dir)))
        except ConfigError as e:
            if args.debug:
                raise
            print(f"error: {e}", file=sys.stderr)
            return 2
        return 0
    try:
        result = run(cfg, out, render=False if args.no_render else None, cache_dir=cache_dir, resume=args.resume,
                     progress=not args.quiet)
    except ConfigError as e:  # an input met while preparing the scene (a bad file, a refused avatar fit)
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        from .checkpoint import load_checkpoint

        saved = load_checkpoint(out)
        where = f"frame {saved.frames_done}" if saved is not None else "frame 0 (no checkpoint yet)"
        command = " ".join(["python scripts/simulate_and_render.py", *(sys.argv[1:] if argv is None else argv)])
        print(f"interrupted; {out} keeps what was done. To continue from {where}: "
              f"{command}{'' if args.resume else ' --resume'}", file=sys.stderr)
        return 130
    t = result.metrics["timing"]
    print(f"wrote {out}/ ({', '.join(p.name for p in result.videos) or 'no video'}, metrics.json, config.resolved.yaml)")
    print(f"time: scene {t['scene_s']:.1f} s{' (from the cache)' if t['scene_cache_hit'] else ''}, simulation {t['sim_s']:.1f} s ({t['substeps']} substeps, "
          f"{t['ms_per_substep']:.1f} ms each; first frame incl. kernel compiles {t['first_frame_s']:.1f} s), "
          f"render {t['render_s']:.1f} s, total {t['total_s']:.1f} s")
    last = result.metrics["per_frame"][-1] if result.metrics["per_frame"] else None
    if last:
        print(f"frame {last['frame']}: mean {last['mean_m']:.4f} m, rmse {last['rmse_m']:.4f} m, "
              f"PCK@1/2/3cm {last['pck_1cm']:.3f}/{last['pck_2cm']:.3f}/{last['pck_3cm']:.3f}")
    return 0


def _solver_overrides(items: list[str]) -> dict:
    """``--solver-option NAME=VALUE`` items as a dict; a name that is no ``SolverOptions`` field, or an item
    without ``=``, is one error naming it and the allowed names; a value of the wrong type (a scalar field's
    annotation) or one ``SolverOptions`` refuses is one error naming the item and what was expected."""
    import dataclasses

    from sim import SolverOptions

    if not items:
        return {}
    import yaml  # only here: a benchmark without overrides runs where PyYAML is not installed

    fields = {f.name: str(f.type) for f in dataclasses.fields(SolverOptions)}
    known = sorted(fields)
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name.strip() not in known:
            raise ValueError(f"--solver-option {item!r}: expected NAME=VALUE with NAME one of {known}")
        out[name.strip()] = parsed = yaml.safe_load(value)
        base, _, optional = fields[name.strip()].partition(" | ")
        allowed = {"bool": (bool,), "int": (int,), "float": (int, float), "str": (str,)}.get(base)
        if allowed is not None and not ((parsed is None and optional == "None")
                                        or (isinstance(parsed, allowed) and (base == "bool") == isinstance(parsed, bool))):
            raise ValueError(f"--solver-option {item!r}: expected {base}{' or null' if optional else ''}, got {parsed!r}")
        try:  # the option's own check, alone (the scene's settings are merged with it later)
            dataclasses.replace(SolverOptions(), **{name.strip(): parsed})
        except (TypeError, ValueError) as e:
            raise ValueError(f"--solver-option {item!r}: {e}") from None
    return out


def main_benchmark(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmark.py",
        description="Time the MPM solver on a scene; with --avatars, Table 3 (per avatar count: basic and decoupled "
                    "substep, kinematic velocity and grids, P2G, G2P, grid update, Kabsch, rendering, peak memory).")
    parser.add_argument("scene", nargs="?", default=None,
                        help="config YAML or prepared scene .npz (default: configs/default.yaml); with --avatars also "
                             "prepared scenes as a path with {n} or a folder of scene_n<N>.npz")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--method", choices=["decoupled", "basic"], default=None,
                        help="default: the config's / decoupled (with --avatars: whose regions, Kabsch and rendering)")
    parser.add_argument("--frames", type=int, default=5, help="timed frames")
    parser.add_argument("--warmup", type=int, default=1, help="untimed frames first")
    parser.add_argument("--substeps", type=int, default=None, help="fixed substeps per frame (default: automatic)")
    parser.add_argument("--save-scene", default=None,
                        help="write the prepared scene .npz (and its .bench.json) here; with --avatars a path with {n} "
                             "or a folder")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    parser.add_argument("--out", default=None,
                        help="also write the result JSON here (with --avatars: a folder for table3.md and table3.json)")
    parser.add_argument("--avatars", default=None, help="Table 3 for these avatar counts, e.g. 1,4 (N side-by-side "
                                                        "copies of the config's scene)")
    parser.add_argument("--gap", type=float, default=None, help="--avatars: copy spacing along x [m] (default: the "
                                                                "scene's width + 0.3 m)")
    parser.add_argument("--prepare-only", action="store_true", help="--avatars with a config: write the scenes, time nothing")
    parser.add_argument("--repeats", type=int, default=10, help="--avatars: repeats of each region, Kabsch and render")
    parser.add_argument("--width", type=int, default=None, help="--avatars: render width [px] (default: the config's)")
    parser.add_argument("--height", type=int, default=None, help="--avatars: render height [px] (default: the config's)")
    parser.add_argument("--no-render", action="store_true", help="--avatars: skip the rendering column")
    parser.add_argument("--compare-plain", action="store_true",
                        help="also time the plain dense reference (../shared/bench/plain_dense_mpm.py, run as a subprocess) "
                             "on the same particle and node counts, alternately with ours (--rounds), and print the ratio")
    parser.add_argument("--rounds", type=int, default=2, help="--compare-plain: rounds of ours then the reference")
    parser.add_argument("--particle-order", choices=["input", "cell"], default="input",
                        help="cell: time the scene with its particles stored in grid order (sim.cell_order within each "
                             "body; pipeline.scene.reorder_particles), the same simulation; input: as prepared")
    parser.add_argument("--plain-reference", default=None, help="--compare-plain: the reference script (default: "
                                                                "../shared/bench/plain_dense_mpm.py beside the checkout)")
    parser.add_argument("--kernel-times", action="store_true",
                        help="CUDA: also the GPU time of each kernel per substep (launched one by one, timed by events)")
    parser.add_argument("--solver-option", dest="solver_options", action="append", default=[], metavar="NAME=VALUE",
                        help="a sim.SolverOptions field over the scene's (A/B of one option, e.g. active_region=true); "
                             "VALUE in YAML")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    try:
        solver_overrides = _solver_overrides(args.solver_options)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    _setup_logging(args.verbose, args.quiet, args.log_file, default_level=logging.WARNING)
    _setup_warp()
    import warp as wp

    from . import benchmark as bench

    device = args.device
    if device == "auto":
        device = "cuda" if wp.is_cuda_available() else "cpu"
    from_npz = args.scene is not None and (args.scene.endswith(".npz") or "{n}" in args.scene
                                           or Path(args.scene).is_dir())
    cfg = None
    if not from_npz:
        from .config import ConfigError, load_config

        try:
            cfg = load_config(args.scene, list(args.overrides) + [f"sim.frames={args.frames + args.warmup}"])
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if args.avatars is not None:
        try:
            counts = bench.parse_counts(args.avatars)
            if cfg is not None:
                scenes = bench.prepare_copies(cfg, counts, args.save_scene, args.gap)
            else:
                scenes = {n: bench.load_bench_scene(p) for n, p in bench.scene_paths(args.scene, counts).items()}
        except (ValueError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.prepare_only:
            return 0
        if args.particle_order == "cell":
            scenes = {n: (bench.cell_ordered(scene), settings) for n, (scene, settings) in scenes.items()}
        method = args.method or (cfg.sim.method if cfg is not None else "decoupled")
        result = bench.benchmark_table3(scenes, device=device, frames=args.frames, warmup_frames=args.warmup,
                                        method=method, repeats=args.repeats, render=not args.no_render,
                                        width=args.width, height=args.height)
        print(bench.table3_markdown(result))
        if args.out:
            print("wrote " + ", ".join(str(p) for p in bench.write_table3(result, args.out)))
        return 0
    if cfg is not None:
        from .scene import save_scene
        from .scene_build import prepare_scene

        scene = prepare_scene(cfg)
        settings = bench.bench_settings(cfg, scene)
        if args.save_scene:
            save_scene(args.save_scene, scene)
            bench.compress_npz(args.save_scene)
            bench.save_bench_settings(args.save_scene, settings)
        method = args.method or cfg.sim.method
    else:
        try:
            scene, settings = bench.load_bench_scene(args.scene)
        except (ValueError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        method = args.method or "decoupled"
    if args.particle_order == "cell":
        scene = bench.cell_ordered(scene)
    kwargs = dict(method=method, frames=args.frames, warmup_frames=args.warmup, substeps=args.substeps,
                  options={**(settings.get("solver_options") or {}), **solver_overrides})
    if args.compare_plain:
        try:
            result = bench.compare_with_plain(scene, device=device, rounds=args.rounds,
                                              reference=args.plain_reference or bench.PLAIN_REFERENCE, **kwargs)
        except (FileNotFoundError, RuntimeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    else:
        result = bench.benchmark_simulation(scene, device=device, kernel_times=args.kernel_times, **kwargs)
    result["particle_order"] = args.particle_order
    if result.get("kernel_ms"):
        print("GPU ms per substep by kernel: " + ", ".join(f"{k} {v:.4f}" for k, v in result["kernel_ms"].items())
              + f"; sum {sum(result['kernel_ms'].values()):.4f}", file=sys.stderr)
    text = json.dumps(result, indent=2)
    print(text)
    if args.compare_plain:
        p = result["plain"]
        plain_ms = sorted(r["plain_ms"] for r in p["rounds"])[len(p["rounds"]) // 2]
        print(f"ours {result['ms_per_substep']:.3f} ms/substep vs plain reference {plain_ms:.3f} ms ({p['particles']} particles, "
              f"{p['grid_nodes']}^3 nodes): {p['speedup']:.2f}x (median of {len(p['rounds'])} rounds; fastest against "
              f"fastest {p['speedup_of_best']:.2f}x)", file=sys.stderr)
    if args.out:
        from ._io import write_atomic

        write_atomic(Path(args.out), text)
    return 0


def main_evaluate(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="evaluate.py",
        description="Run one scene per method; write Table 1 (tracking) and Table 2 (skeleton) as md/csv/json.")
    parser.add_argument("scene", help="config YAML or prepared scene .npz")
    parser.add_argument("--methods", default="basic,decoupled", help="comma-separated: basic,decoupled")
    parser.add_argument("--frames", default=None, help="comma-separated frames (default: the config's eval frames)")
    parser.add_argument("--out", default=None, help="output folder (default: outputs/<name>/eval)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--save-scene", default=None, help="write the prepared scene .npz here")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    parser.add_argument("--no-ground", action="store_true", help="for a scene .npz: no ground plane")
    parser.add_argument("--image-size", type=int, default=256,
                        help="side [px] of the image-space columns' renders (silhouette IoU, PSNR); 0: none")
    parser.add_argument("--resume", action="store_true",
                        help="continue an evaluation into the same --out that was killed or interrupted "
                             "(its checkpoint: OUT/.checkpoint/evaluate.pkl, written about every 60 s)")
    parser.add_argument("--video", action="store_true",
                        help="also write OUT/methods.mp4: the methods side by side (the avatar alone, the same "
                             "automatic camera, every frame, each panel labelled), panels in OUT/videos/")
    parser.add_argument("--video-ghost", action="store_true",
                        help="with --video: lay the LBS target over each panel as a translucent magenta ghost")
    parser.add_argument("--video-size", type=int, default=256, metavar="PX", help="panel side [px] (default 256)")
    _add_backend_flags(parser, what="method")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file)
    _setup_warp()
    from .checkpoint import stop_on_signals

    stop_on_signals()
    import warp as wp

    from .backends import BackendError
    from .evaluate import EvaluationFailed, evaluate_methods, evaluate_methods_on, write_comparison_video, write_tables
    from .scene import load_scene, save_scene

    try:
        backend = _backend_options(args)
        if args.video_size <= 0:
            raise ValueError(f"--video-size must be a positive number of pixels, got {args.video_size}")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    device = ("cuda" if wp.is_cuda_available() else "cpu") if args.device == "auto" else args.device
    frames = [int(f) for f in args.frames.split(",")] if args.frames else None
    options = {}
    if args.scene.endswith(".npz"):
        scene = load_scene(args.scene)
        name = Path(args.scene).stem
        frames = frames or list(range(10, scene.frames, 10))
        if args.no_ground:
            options["ground_y"] = float("-inf")
    else:
        from .config import load_config, solver_options
        from .scene_build import prepare_scene

        cfg = load_config(args.scene, args.overrides)
        frames = frames or [f for f in cfg.eval_frames() if f < cfg.sim.frames]
        if frames and max(frames) >= cfg.sim.frames:
            cfg.sim.frames = max(frames) + 1
        scene = prepare_scene(cfg)
        name = cfg.name
        options = solver_options(cfg)
        options.pop("frame_dt")  # the scene's own frame_dt is used
    if args.save_scene:
        save_scene(args.save_scene, scene)
    out = Path(args.out) if args.out else REPO / "outputs" / name / "eval"
    from .checkpoint import CHECKPOINT_DIR, RunLock
    from .config import ConfigError

    checkpoint = out / CHECKPOINT_DIR / "evaluate.pkl"
    methods = [m.strip() for m in args.methods.split(",")]
    if not args.resume:
        for path in [checkpoint] + [out / CHECKPOINT_DIR / f"evaluate-{m}.pkl" for m in methods]:
            path.unlink(missing_ok=True)
    video = {"video_dir": out / "videos", "video_size": args.video_size, "ghost": args.video_ghost} if args.video else {}
    try:
        with RunLock(out):
            if backend.backend == "local":
                result = evaluate_methods(scene, methods, frames, device=device, solver_options=options,
                                          image_size=args.image_size, checkpoint=checkpoint, progress=not args.quiet,
                                          **video)
            else:  # a task per method; the device is resolved on each worker
                result = evaluate_methods_on(backend, scene, methods, frames, device=args.device,
                                             solver_options=options, image_size=args.image_size,
                                             checkpoint_dir=out / CHECKPOINT_DIR, progress=not args.quiet, **video)
            if video:
                labels = {m: f"{m}: mean {1000 * r['table1'][-1]['mean_m']:.1f} mm at frame {r['table1'][-1]['frame']}"
                          for m, r in result["methods"].items()}
                write_comparison_video(out / "videos", methods, out / "methods.mp4", labels)
                print(out / "methods.mp4")
    except (ConfigError, BackendError, EvaluationFailed) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted; to continue: the same command with --resume (from {checkpoint})", file=sys.stderr)
        return 130
    for p in write_tables(result, out):
        print(p)
    print((out / "table1.md").read_text())
    print((out / "table2.md").read_text())
    return 0


def _add_grid_flags(parser: argparse.ArgumentParser, what: str) -> None:
    """``--grid KEY=V1,V2,...`` (repeatable: the product) and ``--set`` for every ``what``."""
    parser.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                        help="values of a config key (dotted, list indices included: objects.0.mass_kg=0.5,8.0; or an "
                             "alias: dx, substep_safety, cfl, substeps, alpha, fill_spacing, method); repeatable: the "
                             "cartesian product runs")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help=f"override a config value for every {what}; repeatable")


def main_sweep(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sweep.py",
        description="Run time against error: one run (rendering off) per combination of --grid values; writes "
                    "sweep.csv, sweep.json and sweep.png (Pareto plot, with the 'plots' extra).")
    parser.add_argument("config", nargs="?", default=None, help="YAML config (default: configs/default.yaml)")
    _add_grid_flags(parser, "setting")
    parser.add_argument("--frames", default=None, help="evaluated frames, e.g. 10,20 (the runs stop at the last)")
    parser.add_argument("--max-error", type=float, default=None, metavar="M",
                        help="name the cheapest setting whose mean distance at the last frame is <= M [m]")
    parser.add_argument("--out", default=None, help="output folder (default: outputs/<config name>/sweep)")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="overrides sim.device")
    parser.add_argument("--no-cache", action="store_true", help="prepare every scene (no outputs/cache)")
    _add_backend_flags(parser)
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file, default_level=logging.WARNING)
    _setup_warp()

    from .backends import BackendError
    from .config import ConfigError, load_config
    from .sweep import parse_grid, run_sweep

    try:
        backend = _backend_options(args)
        grid = parse_grid(args.grid)
        frames = [int(f) for f in args.frames.split(",")] if args.frames else None
        name = load_config(args.config, args.overrides).name
    except ValueError as e:  # ConfigError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else REPO / "outputs" / name / "sweep"
    try:
        result = run_sweep(args.config, grid, out, overrides=args.overrides, frames=frames, max_error=args.max_error,
                           device=args.device, cache_dir=None if args.no_cache else REPO / "outputs" / "cache",
                           progress=not args.quiet, backend=backend)
    except (ConfigError, BackendError) as e:  # BackendError: Ray could not start or join its cluster
        print(f"error: {e}", file=sys.stderr)
        return 2
    keys = list(grid)
    print(" | ".join([k for k in keys] + ["mean_m", "rmse_m", "pck_2cm", "sim_s", "ms/substep", "substeps",
                                          "particles", "pareto"]))
    for i, r in enumerate(result.rows):
        print(" | ".join([str(r[k]) for k in keys] + [f"{r['mean_m']:.5f}", f"{r['rmse_m']:.5f}", f"{r['pck_2cm']:.3f}",
                                                      f"{r['sim_s']:.2f}", f"{r['ms_per_substep']:.2f}",
                                                      str(r["substeps"]), str(r["particles"]),
                                                      "*" if i in result.pareto else ""])
              + ("" if r["status"] == "ok" else f"  ({r['status']})"))
    if args.max_error is not None:
        if result.cheapest is None:
            print(f"no setting has a mean distance <= {args.max_error:g} m")
        else:
            r = result.rows[result.cheapest]
            print(f"cheapest within {args.max_error:g} m: " + ", ".join(f"{k}={r[k]}" for k in keys)
                  + f" (mean {r['mean_m']:.5f} m, {r['sim_s']:.2f} s)")
    print("wrote " + ", ".join(str(p) for p in result.paths))
    if result.plot_skipped:
        print(result.plot_skipped)
    return 0


def _add_backend_flags(parser: argparse.ArgumentParser, what: str = "run") -> None:
    """``--backend``, ``--address``, ``--gpus-per-run``, ``--cpus-per-run``, ``--max-retries`` (``_backend_options``)."""
    parser.add_argument("--backend", choices=["local", "ray"], default="local",
                        help=f"local: one {what} after another in this process; ray: a Ray task per {what} "
                             "(pip install -e '.[ray]')")
    parser.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                        help="the Ray cluster to join (auto: the one `ray start` runs here); default: a private "
                             "local cluster with this machine's cores")
    parser.add_argument("--gpus-per-run", type=float, default=None, metavar="N",
                        help="GPUs per Ray task where the cluster has GPUs (default 1; CPU-only clusters: 0)")
    parser.add_argument("--cpus-per-run", type=float, default=1.0, metavar="N", help="CPUs per Ray task (default 1)")
    parser.add_argument("--max-retries", type=int, default=3, metavar="N",
                        help="runs of a task whose worker died (it resumes from its checkpoint); default 3")


def _backend_options(args):
    from .backends import BackendOptions, ray_missing

    if args.backend == "ray" and ray_missing():
        raise ValueError(ray_missing())
    return BackendOptions(backend=args.backend, address=args.address, cpus_per_task=args.cpus_per_run,
                          gpus_per_task=args.gpus_per_run, max_retries=args.max_retries)


def main_run_many(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="run_many.py",
        description="One simulation per config x --grid point, here or on a Ray cluster; each into OUT/runs/<config>-"
                    "<hash>/, with OUT/runs.csv and runs.json (status, wall time, key metrics) kept up to date. "
                    "Runs that finished earlier are not recomputed; a run whose worker died resumes from its checkpoint.")
    parser.add_argument("configs", nargs="*", default=None, help="YAML configs (default: configs/default.yaml)")
    _add_grid_flags(parser, "run")
    parser.add_argument("--out", default=None, help="output folder (default: outputs/batch)")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="overrides sim.device")
    parser.add_argument("--no-render", action="store_true", help="simulate and evaluate only (no videos)")
    parser.add_argument("--cache-dir", default=None, metavar="DIR",
                        help="prepared-scene cache (default: outputs/cache); scenes also travel to the workers")
    _add_backend_flags(parser)
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file, default_level=logging.WARNING)
    _setup_warp()

    from .backends import BackendError
    from .batch import plan_batch, run_many
    from .grid import parse_grid

    overrides = list(args.overrides) + ([f"sim.device={args.device}"] if args.device else [])
    try:
        backend = _backend_options(args)
        tasks = plan_batch(args.configs or [None], parse_grid(args.grid), overrides)
    except ValueError as e:  # ConfigError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else REPO / "outputs" / "batch"
    try:
        result = run_many(tasks, out, backend=backend, render=not args.no_render,
                          cache_dir=args.cache_dir or REPO / "outputs" / "cache", progress=not args.quiet)
    except BackendError as e:  # Ray could not start or join its cluster
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted; {out} keeps the finished runs and each unfinished run's checkpoint: run the same "
              "command again to continue", file=sys.stderr)
        return 130
    for r in result.rows:
        metric = (f"mean {r['mean_m']:.4f} m, PCK@2cm {r['pck_2cm']:.3f}, {r['wall_s']:.1f} s"
                  if r["status"] == "ok" else r["error"])
        print(f"{r['name']}: {r['status']}{' (finished earlier)' if r.get('reused') else ''}: {metric}")
    print(f"{len(result.rows) - len(result.failed)} of {len(result.rows)} runs ok; wrote {result.paths[0]}, "
          f"{result.paths[1]}")
    return 1 if result.failed else 0


def main_stress(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="stress_test.py",
        description="Numerical stability of a small avatar-ball scene over Young's modulus, Poisson ratio, density, "
                    "impact speed and time-step settings; writes stress.csv, stress.md, stress_heatmap.png.")
    parser.add_argument("--quick", action="store_true",
                        help="a handful of cases; exit 1 unless every case inside the stable envelope is stable")
    parser.add_argument("--out", default=None, help="output folder (default: outputs/stress[_quick]/)")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="overrides sim.device")
    parser.add_argument("--cache-dir", default=None, metavar="DIR",
                        help="prepared-scene cache to read and fill (default: a temporary one, removed at the end)")
    parser.add_argument("--prepare-only", action="store_true",
                        help="with --cache-dir: prepare every case's scene there and simulate nothing (then run the "
                             "stress map from that cache elsewhere, e.g. on a GPU machine without the body model)")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file, default_level=logging.WARNING)
    _setup_warp()

    from .stress import envelope_failures, full_cases, prepare_stress_scenes, quick_cases, run_stress

    cases = quick_cases() if args.quick else full_cases()
    if args.prepare_only and args.cache_dir is None:
        parser.error("--prepare-only needs --cache-dir DIR (where the prepared scenes go)")
    if args.cache_dir is not None:
        try:
            Path(args.cache_dir).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            print(f"error: --cache-dir {args.cache_dir}: cannot create it ({e.strerror}); give a writable folder",
                  file=sys.stderr)
            return 2
    if args.prepare_only:
        entries = prepare_stress_scenes(cases, args.cache_dir, progress=not args.quiet)
        print(f"prepared {len(entries)} scene(s) for {len(cases)} case(s) in {args.cache_dir}")
        return 0
    out = Path(args.out) if args.out else REPO / "outputs" / ("stress_quick" if args.quick else "stress")
    rows = run_stress(cases, out, device=args.device, cache_dir=args.cache_dir, progress=not args.quiet)
    for r in rows:
        print(f"{r['case']:32s} {r['status']:9s} {'in ' if r['in_envelope'] else 'out'} envelope  "
              f"substeps/frame {r['max_substeps_per_frame'] or '-'}  sim {r['sim_s']:.1f} s  {r['detail'][:120]}")
    print(f"wrote {out / 'stress.csv'}, {out / 'stress.md'}, {out / 'stress_heatmap.png'}")
    failures = envelope_failures(rows)
    if failures:
        print(f"error: {len(failures)} case(s) inside the stable envelope are not stable: "
              + "; ".join(f"{r['case']} ({r['status']}: {r['detail'][:200]})" for r in failures), file=sys.stderr)
        return 1
    print(f"every case inside the stable envelope is stable ({sum(r['in_envelope'] for r in rows)} of {len(rows)})")
    return 0


def main_fit_template(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="fit_template.py",
        description="Fit Anny (frame, unit, shape, canonical pose) to a trained human Gaussian PLY; write template.npz "
                    "(the template format, rig cmu_mb, with canonical_pose), fit_report.json and fit_preview.png.")
    parser.add_argument("ply", help="trained 3DGS / Animatable-Gaussians / GauHuman PLY (INRIA layout)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--pose-hint", choices=["auto", "t", "a", "star", "da"], default="auto",
                        help="canonical pose to fit from (auto: try all four)")
    parser.add_argument("--up", choices=["auto", "+y", "-y", "+z", "-z", "+x", "-x"], default="auto",
                        help="the PLY axis that points up (auto: detected)")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto", help="torch device of the fit")
    parser.add_argument("--iterations", type=int, default=None, help="refinement steps (default 400)")
    parser.add_argument("--body", default=None, metavar="FILE.pt",
                        help="Anny's body exported by python -m gaussians.avatars.anny_body (for machines without anny)")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file)
    _setup_warp()
    import gaussians
    from gaussians.avatars.template_fit import FitOptions, fit_template

    from .fit_template import write_fit_outputs

    try:
        options = FitOptions(pose_hint=args.pose_hint, up=args.up, device=args.device,
                             **({} if args.iterations is None else {"iterations": args.iterations}))
        if not Path(args.ply).is_file():
            raise ValueError(f"{args.ply}: no such file (a trained Gaussian .ply)")
        cloud = gaussians.read_ply(args.ply)
        fit = fit_template(cloud, options, where=args.ply, progress=not args.quiet, body_file=args.body)
    except ValueError as e:  # bad file, not a human, a fit that leaves the Gaussians: one message, no traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    from dataclasses import asdict

    report = dict(fit.report, ply_to_canonical=fit.transform.tolist(), options=asdict(options))
    out = write_fit_outputs(args.out, fit.template, report, cloud=cloud)
    g = report["gaussian_to_surface"]
    f = report["frame"]
    print(f"wrote {out}/ (template.npz, fit_report.json, fit_preview.png)")
    print(f"frame: up {f['up']}, forward {f['forward']}, unit {f['unit']} (height {f['height_m']:.3f} m); pose "
          f"{report['pose_hypothesis']}; Gaussian->surface mean {1e3 * g['mean_m']:.1f} mm, p90 {1e3 * g['p90_m']:.1f} mm, "
          f"{100 * g['far_fraction']:.1f} % over {100 * g['far_m']:.0f} cm; {report['seconds']:.1f} s on {report['device']}")
    print(f"use it: avatar: {{type: ply, path: {args.ply}, template: {Path(out) / 'template.npz'}, "
          f"ply_transform: <fit_report.json ply_to_canonical>}} (or leave template unset: the same fit runs automatically)")
    return 0


def _triple(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"must be three comma-separated numbers x,y,z, got {text!r}")
    return values


def main_render_ply(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="render_ply.py", description="Render a 3D Gaussian Splatting PLY (INRIA layout) to a PNG; the default view frames the 2nd-98th percentile box of the means, --up defaults to 0,-1,0 for a trained scene far from the origin (COLMAP y-down) else 0,1,0.")
    parser.add_argument("ply", type=Path, help="input .ply")
    parser.add_argument("--out", type=Path, required=True, help="output .png (written atomically)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--fov-deg", type=float, default=45.0, help="vertical field of view [deg]")
    parser.add_argument("--eye", type=_triple, default=None, help="camera centre x,y,z (world units)")
    parser.add_argument("--target", type=_triple, default=None, help="look-at point x,y,z")
    parser.add_argument("--up", type=_triple, default=None, help="world up x,y,z (default: guessed)")
    parser.add_argument("--background", type=_triple, default=(1.0, 1.0, 1.0), help="RGB in [0, 1]")
    parser.add_argument("--antialiased", action="store_true", help="gsplat antialiased opacity compensation")
    parser.add_argument("--device", default=None, help="Warp device (default: auto)")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file)
    try:
        from render import render_ply

        render_ply(args.ply, args.out, width=args.width, height=args.height, fov_deg=args.fov_deg, eye=args.eye,
                   target=args.target, up=args.up, background=args.background, antialiased=args.antialiased,
                   device=args.device)
    except ValueError as e:
        parser.error(str(e))
    return 0


def main_gallery(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="make_gallery.py",
        description="One contact sheet (a row per run: its key frames, labelled with the scene name and its peak "
                    "avatar deviation) and a tiled MP4 montage of run folders (each with video.mp4 and metrics.json).")
    parser.add_argument("runs", nargs="*", metavar="RUN_DIR", help="run folders (outputs of simulate_and_render.py)")
    parser.add_argument("--out", required=True, help="output folder: gallery.png, montage.mp4")
    parser.add_argument("--frames", default="auto",
                        help="auto (5 evenly spaced, one moved to the peak-deviation frame) or video frames i,j,k")
    parser.add_argument("--height", type=int, default=160, help="tile height [px] in the sheet and the montage")
    parser.add_argument("--no-montage", action="store_true", help="write the contact sheet only")
    parser.add_argument("--configs", nargs="+", default=[], metavar="CONFIG",
                        help="also these configs: run first (rendering on) unless RUN_DIR/<name> has a video already")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                        help="override a value of every --configs config; repeatable")
    parser.add_argument("--run-dir", default=None, help="where --configs runs go (default: outputs/)")
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default=None, help="--configs: overrides sim.device")
    parser.add_argument("--no-cache", action="store_true", help="--configs: prepare every scene (no outputs/cache)")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file)

    from .gallery import make_gallery, parse_frames, run_missing_configs

    try:
        frames = parse_frames(args.frames)
        folders = list(args.runs)
        if args.configs:
            _setup_warp()
            from sim import SimulationError

            overrides = list(args.overrides) + ([f"sim.device={args.device}"] if args.device else [])
            try:
                folders += run_missing_configs(args.configs, overrides, Path(args.run_dir) if args.run_dir else REPO / "outputs",
                                               cache_dir=None if args.no_cache else REPO / "outputs" / "cache",
                                               progress=not args.quiet)
            except SimulationError as e:  # the run kept its video so far; the gallery would show a broken scene
                raise ValueError(f"a --configs run stopped: {e}") from None
        result = make_gallery(folders, args.out, frames, args.height, montage=not args.no_montage)
    except ValueError as e:  # a missing folder or video, bad --frames, a config error (ConfigError is a ValueError)
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {result.sheet_path} ({len(result.runs)} rows, {result.sheet.image.shape[1]}x{result.sheet.image.shape[0]})")
    if result.montage_path is not None:
        h, w = result.montage_size
        print(f"wrote {result.montage_path} ({result.montage_frames} frames, {w}x{h})")
    for label in result.sheet.labels:
        print("  " + label)
    return 0


def main_view(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="view.py",
        description="Play a run's exported frames in the browser (viser): a frame slider, play / pause and speed, "
                    "the Gaussians, the particles by kind, the run's cameras and the ground. The run must have been "
                    "made with --export-ply and/or --export-particles.")
    parser.add_argument("run_dir", help="a run's output folder (simulate_and_render.py --out)")
    parser.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1; 0.0.0.0 for other machines)")
    _add_logging_flags(parser)
    args = parser.parse_args(argv)
    _setup_logging(args.verbose, args.quiet, args.log_file, default_level=logging.WARNING)
    from .viewer import RunViewer, scan_run, viser_missing

    missing = viser_missing()
    if missing:
        print(f"error: {missing}", file=sys.stderr)
        return 2
    try:
        run = scan_run(args.run_dir)
        viewer = RunViewer(run, host=args.host, port=args.port)
    except (ValueError, OSError) as e:  # no exports, an unreadable frame, a port in use
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"viewing {run.out_dir} ({len(run.frames)} frames, {len(run.splats)} splat sets"
          f"{', particles' if run.particles else ''}{', cameras' if run.cameras else ''}) at {viewer.url}; "
          "Ctrl-C to stop", flush=True)
    try:
        while True:
            import time

            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0
