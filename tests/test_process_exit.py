"""A process that ran Python FMUs exits cleanly: no invalid memory access at exit (valgrind).

This is the deterministic form of the old exit-134 crash (docs/master.md, "Process exit
with Python FMUs"). The three processes under valgrind start together and are waited for
by the tests that read them.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SUPPRESSIONS = Path(__file__).parent / "valgrind" / "glibc.supp"
VALGRIND = shutil.which("valgrind")

pytestmark = pytest.mark.skipif(VALGRIND is None, reason="valgrind is not installed (Debian package valgrind)")


@pytest.fixture(scope="module")
def under_valgrind(build_dir, reference_fmu, tmp_path_factory):
    """run, gate and FMPy's simulate_fmu of a Python FMU, each under valgrind, started at once."""
    import os

    root = Path(__file__).resolve().parent.parent
    cwd = tmp_path_factory.mktemp("valgrind")
    shutil.copytree(root / "scenarios", cwd / "scenarios")
    env = dict(os.environ, HFV_COSIM_BUILD_DIR=str(build_dir), PYTHONPATH=str(root))
    fmpy_alone = ("import cosim.engine.fmu_library, fmpy\n"
                  f"r = fmpy.simulate_fmu({str(reference_fmu)!r}, stop_time=0.01, output_interval=0.001)\n"
                  "print(len(r))\n")
    commands = {
        "run": ["-m", "cosim.cli", "run", "--scenario", "scenarios/nominal.toml", "--stop-time", "0.01",
                "--no-figures"],
        "gate": ["-m", "cosim.cli", "gate", "--controller", "sacd", "--stop-time", "0.01", "--max-V-err", "1",
                 "--max-h-err", "3", "--junit", "gate.xml"],
        "fmpy": ["-c", fmpy_alone],
    }
    procs = {name: subprocess.Popen([VALGRIND, f"--suppressions={SUPPRESSIONS}", "--error-exitcode=99",
                                     sys.executable, *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for name, args in commands.items()}
    done = {}

    def result(name: str):
        if name not in done:
            out, err = procs[name].communicate(timeout=900)
            done[name] = (procs[name].returncode, err)
        return done[name]

    yield cwd, result
    for p in procs.values():
        if p.poll() is None:
            p.kill()


def assert_clean(returncode: int, stderr: str) -> None:
    assert "Invalid read" not in stderr and "Invalid write" not in stderr, stderr[-4000:]
    assert "ERROR SUMMARY: 0 errors" in stderr, stderr[-4000:]
    assert returncode == 0, stderr[-4000:]


def test_run_with_python_fmus_exits_without_invalid_access(under_valgrind):
    cwd, result = under_valgrind
    assert_clean(*result("run"))
    assert (cwd / "results" / "nominal" / "metrics.json").exists()


def test_gate_with_python_fmus_exits_without_invalid_access(under_valgrind):
    cwd, result = under_valgrind
    assert_clean(*result("gate"))
    assert (cwd / "gate.xml").exists()


def test_python_fmu_simulated_by_fmpy_alone_exits_without_invalid_access(under_valgrind):
    """FMPy's own simulate_fmu loads and frees the library; the exit hook still releases it in order."""
    assert_clean(*under_valgrind[1]("fmpy"))


def test_unpacked_folders_are_gone_after_the_process_exits(scratch, tmp_path):
    cwd, env = scratch
    tmp = tmp_path / "tmpdir"
    tmp.mkdir()
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--stop-time", "0.05", "--no-figures"],
                          cwd=cwd, env=dict(env, TMPDIR=str(tmp)), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(tmp.iterdir()) == []
