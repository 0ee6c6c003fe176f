"""The Python controller FMUs run in a plain C host (tests/c/fmu_host.c), whatever the shell's Python is.

A controller FMU's linux64 binary is the builder's launcher (controller/c/python_launcher.c) with pythonfmu's
binary beside it: where no Python runs, it starts the Python that built the FMU (controller/build.py,
`python_record`), ignoring PATH, PYTHONHOME, PYTHONPATH and an active venv; where that Python is missing,
fmi2Instantiate returns NULL with one logged line naming it. The host's results equal FMPy's, to the bit.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from controller.build import PYTHONFMU_SUFFIX, python_launcher, python_library, python_record
from plant_fmu.build import fmi_headers_dir

from .conftest import ROOT

if python_library() is None:
    pytest.skip("this Python is linked statically: a C host has no library of it to load (docs/controllers.md)",
                allow_module_level=True)

TRIM = {"V": 7700.0, "h": 85000.0, "gamma": 0.0, "theta": 0.0287262, "Q": 0.0, "V_ref": 7700.0, "V_ref_dot": 0.0,
        "h_ref": 85000.0, "h_ref_dot": 0.0, "h_ref_ddot": 0.0}
INPUTS = {**TRIM, "V": 7699.5, "h": 85001.0}  # off trim, so that the law works
STEPS = 2000
CONTROLLERS = ["SacdController.fmu", "LqrController.fmu", "NbcController.fmu"]
SYSTEM_PATH = "/usr/bin:/bin"  # what `env -i PATH=/usr/bin:/bin` leaves; Debian's python3 is the first there
# Modules every controller imports, shadowed in a PYTHONPATH that must not be used.
DECOYS = ("json", "math", "numpy")


@dataclass
class Unpacked:
    description: object  # the FMU's model description (FMPy's)
    folder: Path

    @property
    def ident(self) -> str:
        return self.description.coSimulation.modelIdentifier

    @property
    def library(self) -> Path:
        return self.folder / "binaries" / "linux64" / f"{self.ident}.so"

    @property
    def vr(self) -> dict[str, int]:
        return {v.name: v.valueReference for v in self.description.modelVariables}


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    subprocess.run(["gcc", "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                    "-O1", f"-I{fmi_headers_dir()}", str(ROOT / "tests" / "c" / "fmu_host.c"), "-o", str(exe),
                    "-ldl"], check=True, capture_output=True)
    return exe


@pytest.fixture(scope="module")
def unpacked(build_dir, tmp_path_factory) -> dict[str, Unpacked]:
    root = tmp_path_factory.mktemp("unpacked")
    return {name: Unpacked(read_model_description(str(build_dir / name)),
                           Path(extract(str(build_dir / name), str(root / name))))
            for name in CONTROLLERS}


@pytest.fixture(scope="module")
def fmpy_outputs(unpacked) -> dict[str, list[float]]:
    """Each controller's Phi and delta_e after STEPS steps in FMPy, in this (Python) process."""
    return {name: fmpy_run(u) for name, u in unpacked.items()}


def fmpy_run(u: Unpacked, steps: int = STEPS) -> list[float]:
    vr = u.vr
    s = FMU2Slave(guid=u.description.guid, unzipDirectory=str(u.folder), modelIdentifier=u.ident, instanceName="host")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.setReal([vr[k] for k in INPUTS], list(INPUTS.values()))
    s.enterInitializationMode()
    s.exitInitializationMode()
    for k in range(steps):
        s.setReal([vr[k_] for k_ in INPUTS], list(INPUTS.values()))
        s.doStep(k * 1e-3, 1e-3)
    out = s.getReal([vr["Phi"], vr["delta_e"]])
    s.terminate()
    s.freeInstance()
    return list(out)


def run_host(host: Path, u: Unpacked, env: dict[str, str], cwd: Path, steps: int = STEPS,
             library: Path | None = None) -> subprocess.CompletedProcess:
    vr = u.vr
    return subprocess.run([str(host), str(library or u.library), u.description.guid, (u.folder / "resources").as_uri(),
                           str(steps), "0.001", *(f"{vr[k]}={v!r}" for k, v in INPUTS.items()), f"@{vr['Phi']}",
                           f"@{vr['delta_e']}"], capture_output=True, text=True, env=env, timeout=120, cwd=cwd)


def outputs(proc: subprocess.CompletedProcess) -> list[float]:
    return [float(line.split()[1]) for line in proc.stdout.splitlines()]


def logged(proc: subprocess.CompletedProcess) -> list[str]:
    """The lines the host's FMI logger printed ("[instance status category] message")."""
    return [line for line in proc.stderr.splitlines() if line.startswith("[")]


def shell(kind: str, tmp_path: Path) -> dict[str, str]:
    """The environment of a C host started from a shell whose Python is not the FMU's."""
    here = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    if kind == "this shell":  # the test's own, the building Python's folder on PATH
        return here
    if kind == "env -i":
        return {"PATH": SYSTEM_PATH}
    if kind == "Debian python3 first on PATH":
        return {**here, "PATH": f"{SYSTEM_PATH}:{here.get('PATH', '')}"}
    if kind == "a venv without numpy":  # activated, as its bin/activate leaves it
        venv = tmp_path / "venv"
        base = "/usr/bin/python3" if Path("/usr/bin/python3").exists() else sys.executable
        subprocess.run([base, "-m", "venv", "--without-pip", str(venv)], check=True, capture_output=True)
        return {**here, "VIRTUAL_ENV": str(venv), "PATH": f"{venv / 'bin'}:{here.get('PATH', '')}"}
    if kind == "PYTHONHOME and PYTHONPATH elsewhere":
        decoys = tmp_path / "decoys"
        decoys.mkdir()
        for module in DECOYS:
            (decoys / f"{module}.py").write_text(f"raise ImportError('{module} from PYTHONPATH: the wrong Python')\n")
        return {**here, "PYTHONHOME": "/usr", "PYTHONPATH": str(decoys)}
    raise AssertionError(kind)


SHELLS = ["this shell", "env -i", "Debian python3 first on PATH", "a venv without numpy",
          "PYTHONHOME and PYTHONPATH elsewhere"]


def test_the_binary_is_the_launcher_with_pythonfmus_beside_it(unpacked):
    for u in unpacked.values():
        assert u.library.stat().st_size < 100_000  # the launcher, not pythonfmu's C++ library
        assert (u.library.parent / f"{u.ident}{PYTHONFMU_SUFFIX}").exists()


@pytest.mark.parametrize("kind", SHELLS)
@pytest.mark.parametrize("name", CONTROLLERS)
def test_a_controller_fmu_runs_in_a_c_host_with_the_python_that_built_it(name, kind, unpacked, fmpy_outputs, host,
                                                                         tmp_path):
    if kind == "Debian python3 first on PATH" and not Path("/usr/bin/python3").exists():
        pytest.skip("no /usr/bin/python3 here (Debian package python3)")
    env = shell(kind, tmp_path)
    if kind == "Debian python3 first on PATH":
        assert os.path.realpath(shutil.which("python3", path=env["PATH"])) != os.path.realpath(sys.executable)
    proc = run_host(host, unpacked[name], env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert outputs(proc) == fmpy_outputs[name]  # the same law, the same bits, whoever hosts it


def wrong_python(u: Unpacked, tmp_path: Path, missing: str) -> tuple[Unpacked, dict[str, str]]:
    """A copy of an FMU whose launcher records a Python that is not here, and that record."""
    record = python_record()
    gone = tmp_path / "gone" / f"python{record['version']}"
    if missing == "the whole Python":
        record = {**record, "executable": str(gone / "bin" / "python3"),
                  "library": str(gone / "lib" / Path(record["library"]).name)}
    else:  # a venv deleted since the build: its base interpreter is still there
        record = {**record, "executable": str(tmp_path / "deleted-venv" / "bin" / "python")}
    copy = Unpacked(u.description, tmp_path / "copy")
    shutil.copytree(u.folder, copy.folder)
    copy.library.write_bytes(python_launcher(u.ident, record))
    return copy, record


@pytest.mark.parametrize("missing", ["the whole Python", "its executable"])
def test_where_its_python_is_missing_instantiate_fails_with_one_line_naming_it(missing, unpacked, host, tmp_path):
    copy, record = wrong_python(unpacked["LqrController.fmu"], tmp_path, missing)
    proc = run_host(host, copy, {"PATH": SYSTEM_PATH}, tmp_path, steps=1)
    assert proc.returncode == 4, proc.stderr  # the host's "fmi2Instantiate returned NULL": no signal, no crash
    assert proc.stderr.endswith("fmi2Instantiate returned NULL\n")
    [line] = logged(proc)
    assert (f"LqrController.fmu needs the Python it was built with, Python {record['version']} at "
            f"{record['executable']} (library {record['library']})") in line
    assert "Failed to load" not in proc.stderr and "Traceback" not in proc.stderr


def test_another_pythons_library_loaded_first_is_refused_in_one_line(unpacked, host, tmp_path):
    """The old advice `LD_PRELOAD=libpython...` with another Python's library: pythonfmu's binary would bind to
    that uninitialized interpreter and crash; the launcher says so instead."""
    ours = Path(python_record()["library"]).resolve()
    others = [p for p in sorted(Path("/usr/lib").glob("*/libpython3*.so.1.0")) if p.resolve() != ours]
    if not others:
        pytest.skip("no other Python's library here (Debian package libpython3.11)")
    proc = run_host(host, unpacked["LqrController.fmu"], {"PATH": SYSTEM_PATH, "LD_PRELOAD": str(others[0])},
                    tmp_path, steps=1)
    assert proc.returncode == 4, proc.stderr
    [line] = logged(proc)
    assert "LqrController.fmu needs the Python it was built with" in line
    assert f"another Python library comes first in this process ({others[0]})" in line


def test_in_a_python_host_the_recorded_python_is_not_needed(unpacked, tmp_path):
    """FMPy in this process: the launcher finds a Python running and hands the FMU to it."""
    copy, _ = wrong_python(unpacked["LqrController.fmu"], tmp_path, "the whole Python")
    assert np.isfinite(fmpy_run(copy, steps=10)).all()


def test_pythonfmus_binary_alone_does_not_load_in_a_c_host(unpacked, host, tmp_path):
    """What the launcher fixes, shown: pythonfmu's binary as it comes is not linked against libpython."""
    u = unpacked["LqrController.fmu"]
    proc = run_host(host, u, shell("this shell", tmp_path), tmp_path, steps=1,
                    library=u.library.parent / f"{u.ident}{PYTHONFMU_SUFFIX}")
    assert proc.returncode == 3 and "undefined symbol: _Py_NoneStruct" in proc.stderr


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed (Debian package valgrind)")
def test_a_c_host_exits_without_touching_freed_memory(unpacked, host, tmp_path):
    """pythonfmu's library destructor reads its freed interpreter helper at exit unless the FMU registered
    the release before it (controller/fmus/fmu_support.py, release_at_exit, through the launcher's
    finalizePythonInterpreter): valgrind finds no invalid access, in the launcher's start of Python either."""
    u = unpacked["LqrController.fmu"]
    vr = u.vr
    proc = subprocess.run(["valgrind", f"--suppressions={ROOT / 'tests' / 'valgrind' / 'glibc.supp'}",
                           "--error-exitcode=99", str(host), str(u.library), u.description.guid,
                           (u.folder / "resources").as_uri(), "10", "0.001",
                           *(f"{vr[k]}={v!r}" for k, v in INPUTS.items()), f"@{vr['Phi']}"],
                          capture_output=True, text=True, env={"PATH": SYSTEM_PATH}, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Invalid read" not in proc.stderr and "Invalid write" not in proc.stderr

