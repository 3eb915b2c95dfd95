"""``--quiet`` and ``--log-file`` for batch use: no progress bar or info lines on stderr, the full log in the file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SETS = ["avatar.num_gaussians=1000", "sim.dx_m=0.06", "sim.frames=2", "eval.frames=[2]", "sim.device=cpu"]


def test_quiet_keeps_stderr_clean_and_the_log_file_has_everything(tmp_path):
    log = tmp_path / "logs" / "run.log"
    cmd = [sys.executable, str(REPO / "scripts" / "simulate_and_render.py"), "--out", str(tmp_path / "out"), "--no-render",
           "--quiet", "--log-file", str(log), *[a for s in SETS for a in ("--set", s)]]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "frame/s" not in done.stderr and "%|" not in done.stderr and " INFO " not in done.stderr, done.stderr[-2000:]
    text = log.read_text()
    assert " INFO " in text and "MPM:" in text, text[-2000:]
    assert "wrote" in done.stdout  # the summary still goes to stdout


def test_every_command_takes_the_same_logging_flags(capsys):
    import pytest

    from pipeline import cli

    for main in (cli.main_simulate, cli.main_benchmark, cli.main_evaluate, cli.main_sweep, cli.main_stress,
                 cli.main_fit_template, cli.main_gallery, cli.main_render_ply, cli.main_run_many, cli.main_view):
        with pytest.raises(SystemExit):
            main(["--help"])
        text = capsys.readouterr().out
        for flag in ("--quiet", "--log-file", "--verbose"):
            assert flag in text, (main.__name__, flag)


def test_a_quiet_sweep_logs_into_its_file_only(tmp_path):
    log = tmp_path / "sweep.log"
    cmd = [sys.executable, str(REPO / "scripts" / "sweep.py"), "--out", str(tmp_path / "sweep"), "--grid", "sim.frames=2",
           "--quiet", "--log-file", str(log), "-v", *[a for s in SETS for a in ("--set", s)]]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "%|" not in done.stderr and " INFO " not in done.stderr and " DEBUG " not in done.stderr, done.stderr[-2000:]
    text = log.read_text()
    assert " DEBUG " in text and "MPM:" in text, text[-2000:]  # -v: debug into the file
    assert "wrote" in done.stdout
