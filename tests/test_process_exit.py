"""A process that ran Python FMUs exits cleanly: no invalid memory access at exit (valgrind)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SUPPRESSIONS = Path(__file__).parent / "valgrind" / "glibc.supp"
VALGRIND = shutil.which("valgrind")

needs_valgrind = pytest.mark.skipif(VALGRIND is None, reason="valgrind is not installed (Debian package valgrind)")


def under_valgrind(args: list[str], cwd: Path, env: dict) -> subprocess.CompletedProcess:
    cmd = [VALGRIND, f"--suppressions={SUPPRESSIONS}", "--error-exitcode=99", sys.executable, *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def assert_clean(proc: subprocess.CompletedProcess, expected_exit: int = 0) -> None:
    assert "Invalid read" not in proc.stderr and "Invalid write" not in proc.stderr, proc.stderr[-4000:]
    assert "ERROR SUMMARY: 0 errors" in proc.stderr, proc.stderr[-4000:]
    assert proc.returncode == expected_exit, proc.stderr[-4000:]


@needs_valgrind
def test_run_with_python_fmus_exits_without_invalid_access(scratch):
    cwd, env = scratch
    proc = under_valgrind(["-m", "cosim.cli", "run", "--scenario", "scenarios/nominal.toml", "--stop-time", "0.01",
                           "--no-figures"], cwd, env)
    assert_clean(proc)
    assert (cwd / "results" / "nominal" / "metrics.json").exists()


@needs_valgrind
def test_gate_with_python_fmus_exits_without_invalid_access(scratch):
    cwd, env = scratch
    proc = under_valgrind(["-m", "cosim.cli", "gate", "--controller", "sacd", "--stop-time", "0.01",
                           "--max-V-err", "1", "--max-h-err", "3", "--junit", "gate.xml"], cwd, env)
    assert_clean(proc)
    assert (cwd / "gate.xml").exists()


@needs_valgrind
def test_python_fmu_simulated_by_fmpy_alone_exits_without_invalid_access(scratch, reference_fmu):
    """FMPy's own simulate_fmu loads and frees the library; the exit hook still releases it in order."""
    cwd, env = scratch
    script = ("import cosim.fmu_library, fmpy, sys\n"
              f"r = fmpy.simulate_fmu({str(reference_fmu)!r}, stop_time=0.01, output_interval=0.001)\n"
              "print(len(r))\n")
    proc = under_valgrind(["-c", script], cwd, env)
    assert_clean(proc)


def test_unpacked_folders_are_gone_after_the_process_exits(scratch, tmp_path):
    cwd, env = scratch
    tmp = tmp_path / "tmpdir"
    tmp.mkdir()
    env = dict(env, TMPDIR=str(tmp))
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--stop-time", "0.05", "--no-figures"],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(tmp.iterdir()) == []
