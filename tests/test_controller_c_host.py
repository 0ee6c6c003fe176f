"""The Python controller FMUs load and run in a plain C host (tests/c/fmu_host.c), without LD_PRELOAD.

pythonfmu's binary is not linked against libpython; the builder adds what a C host needs at build time
(controller/build.py, `c_host_ready`). The host's results equal FMPy's, to the bit.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from controller.build import PYTHON_GLOBAL_LIBRARY, patchelf_program, python_library
from plant_fmu.build import fmi_headers_dir

from .conftest import ROOT

if python_library() is None:
    pytest.skip("this Python is linked statically: its FMUs need LD_PRELOAD in a C host (docs/controllers.md)",
                allow_module_level=True)

TRIM = {"V": 7700.0, "h": 85000.0, "gamma": 0.0, "theta": 0.0287262, "Q": 0.0, "V_ref": 7700.0, "V_ref_dot": 0.0,
        "h_ref": 85000.0, "h_ref_dot": 0.0, "h_ref_ddot": 0.0}
INPUTS = {**TRIM, "V": 7699.5, "h": 85001.0}  # off trim, so that the law works
STEPS = 2000


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    subprocess.run(["gcc", "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                    "-O1", f"-I{fmi_headers_dir()}", str(ROOT / "tests" / "c" / "fmu_host.c"), "-o", str(exe),
                    "-ldl"], check=True, capture_output=True)
    return exe


def fmpy_run(fmu: Path, md) -> list[float]:
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="host")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.setReal([vr[k] for k in INPUTS], list(INPUTS.values()))
    s.enterInitializationMode()
    s.exitInitializationMode()
    for k in range(STEPS):
        s.setReal([vr[k_] for k_ in INPUTS], list(INPUTS.values()))
        s.doStep(k * 1e-3, 1e-3)
    out = s.getReal([vr["Phi"], vr["delta_e"]])
    s.terminate()
    s.freeInstance()
    return list(out)


@pytest.mark.parametrize("name", ["SacdController.fmu", "LqrController.fmu", "NbcController.fmu"])
def test_a_python_controller_fmu_runs_in_a_plain_c_host_without_ld_preload(name, build_dir, host, tmp_path):
    fmu = build_dir / name
    md = read_model_description(str(fmu))
    unzipped = Path(extract(str(fmu), str(tmp_path / "u")))
    ident = md.coSimulation.modelIdentifier
    assert (unzipped / "binaries" / "linux64" / PYTHON_GLOBAL_LIBRARY).exists()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    proc = subprocess.run([str(host), str(unzipped / "binaries" / "linux64" / f"{ident}.so"), md.guid,
                           (unzipped / "resources").as_uri(), str(STEPS), "0.001",
                           *(f"{vr[k]}={v!r}" for k, v in INPUTS.items()), f"@{vr['Phi']}", f"@{vr['delta_e']}"],
                          capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = [float(line.split()[1]) for line in proc.stdout.splitlines()]
    assert np.array_equal(got, fmpy_run(fmu, md))  # the same law, the same bits, whoever hosts it


def test_without_the_builders_addition_a_c_host_cannot_load_it(build_dir, host, tmp_path):
    """What the builder's addition fixes, shown: pythonfmu's binary as it comes does not load."""
    fmu = build_dir / "LqrController.fmu"
    md = read_model_description(str(fmu))
    unzipped = Path(extract(str(fmu), str(tmp_path / "u")))
    so = unzipped / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    subprocess.run([patchelf_program(), "--remove-needed", PYTHON_GLOBAL_LIBRARY, "--remove-needed",
                    python_library()[0], str(so)], check=True)
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD",)}
    proc = subprocess.run([str(host), str(so), md.guid, (unzipped / "resources").as_uri(), "1", "0.001"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 3 and "undefined symbol: _Py_NoneStruct" in proc.stderr


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed (Debian package valgrind)")
def test_a_c_host_exits_without_touching_freed_memory(build_dir, host, tmp_path):
    """pythonfmu's library destructor reads its freed interpreter helper at exit unless the FMU registered
    the release before it (controller/fmus/fmu_support.py, release_at_exit): valgrind finds no invalid access."""
    fmu = build_dir / "LqrController.fmu"
    md = read_model_description(str(fmu))
    unzipped = Path(extract(str(fmu), str(tmp_path / "u")))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    proc = subprocess.run(["valgrind", f"--suppressions={ROOT / 'tests' / 'valgrind' / 'glibc.supp'}",
                           "--error-exitcode=99", str(host),
                           str(unzipped / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"), md.guid,
                           (unzipped / "resources").as_uri(), "10", "0.001",
                           *(f"{vr[k]}={v!r}" for k, v in INPUTS.items()), f"@{vr['Phi']}"],
                          capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Invalid read" not in proc.stderr and "Invalid write" not in proc.stderr
