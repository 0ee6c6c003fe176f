"""Session fixtures: the real plant FMU, built once from this checkout."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model, FMU2Slave

import cosim.engine.fmu_library  # noqa: F401  (releases pythonfmu libraries in order at exit: clean pytest exit)
from plant_fmu.fmi2_ctypes import LogCapture
from plant_fmu.build import build


@pytest.fixture(scope="session")
def plant_fmu(tmp_path_factory) -> Path:
    """HfvPlant.fmu built by the project's builder."""
    return build(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def plant_dir(plant_fmu, tmp_path_factory) -> Path:
    """The plant FMU extracted once."""
    return Path(extract(str(plant_fmu), str(tmp_path_factory.mktemp("plant_unzipped"))))


@pytest.fixture(scope="session")
def plant_md(plant_fmu):
    return read_model_description(str(plant_fmu))


@pytest.fixture(scope="session")
def vr(plant_md) -> dict[str, int]:
    return {v.name: v.valueReference for v in plant_md.modelVariables}


class Instance:
    """An FMPy instance of the plant with a log that keeps the FMU's messages."""

    def __init__(self, md, unzip_dir, kind: str, name: str, start: dict[str, float] | None = None):
        cls = FMU2Slave if kind == "cs" else FMU2Model
        ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.log = LogCapture()
        self.fmu = cls(guid=md.guid, unzipDirectory=str(unzip_dir), modelIdentifier=ident, instanceName=name)
        self.fmu.instantiate(callbacks=self.log.callbacks)
        self.fmu.setupExperiment(startTime=0.0)
        if start:
            self.set(**start)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, **values: float) -> None:
        reals = {k: v for k, v in values.items() if self.type[k] == "Real"}
        ints = {k: v for k, v in values.items() if self.type[k] == "Integer"}
        if reals:
            self.fmu.setReal([self.vr[k] for k in reals], list(reals.values()))
        if ints:
            self.fmu.setInteger([self.vr[k] for k in ints], list(ints.values()))

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[k] for k in names])

    def free(self) -> None:
        self.fmu.freeInstance()


@pytest.fixture
def make_instance(plant_md, plant_dir):
    """Factory of initialized plant instances ('cs' or 'me'), freed after the test."""
    made: list[Instance] = []

    def make(kind: str = "cs", name: str = "plant", **start: float) -> Instance:
        inst = Instance(plant_md, plant_dir, kind, name, start)
        made.append(inst)
        return inst

    yield make
    for inst in made:
        inst.free()


@pytest.fixture(scope="session")
def plant_copy(plant_fmu, tmp_path_factory):
    """A writable copy of the plant FMU, for tests that modify one."""

    def copy(name: str) -> Path:
        dest = tmp_path_factory.mktemp("copy") / name
        shutil.copyfile(plant_fmu, dest)
        return dest

    return copy


@pytest.fixture(scope="session")
def build_dir(plant_fmu, tmp_path_factory) -> Path:
    """A build directory holding all of the project's FMUs (the plant is the session's)."""
    from cosim.config import catalog
    from plant_fmu.build import MODEL_NAME, inputs_digest

    d = tmp_path_factory.mktemp("build")
    shutil.copyfile(plant_fmu, d / plant_fmu.name)
    (d / f".{MODEL_NAME}.digest").write_text(inputs_digest())
    catalog.reference(d)
    catalog.controller("lqr", d)
    catalog.controller("sacd", d)
    catalog.controller("nbc", d)
    return d


@pytest.fixture(scope="session")
def reference_fmu(build_dir) -> Path:
    return build_dir / "HfvReference.fmu"


@pytest.fixture(scope="session")
def lqr_fmu(build_dir) -> Path:
    return build_dir / "LqrController.fmu"


@pytest.fixture(scope="session")
def sacd_fmu(build_dir) -> Path:
    return build_dir / "SacdController.fmu"


@pytest.fixture
def cli_env(build_dir, monkeypatch, tmp_path):
    """Run the CLI in a fresh directory with the session's FMUs."""
    monkeypatch.setenv("HFV_COSIM_BUILD_DIR", str(build_dir))
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture(scope="session")
def nominal_runs(build_dir, tmp_path_factory):
    """The nominal scenario with the LQR controller at 1 ms, once per scheme (shared by several tests)."""
    from cosim.jobs.run import run_scenario

    runs = {}
    for scheme in ("gauss-seidel", "jacobi"):
        out = tmp_path_factory.mktemp(f"nominal-{scheme}")
        runs[scheme] = (run_scenario("nominal", out, controller="lqr", scheme=scheme, build_dir=build_dir), out)
    return runs


MISBEHAVING = {"hfv_test_crashing_controller": ("crash", "CrashingController"),
               "hfv_test_discarding_controller": ("discard", "DiscardingController"),
               "hfv_test_hanging_controller": ("hang", "HangingController"),
               "hfv_test_half_controller": ("half", "HalfController")}


@pytest.fixture(scope="session")
def test_fmu(tmp_path_factory):
    """Build one of the misbehaving test controller FMUs (tests/fmus/misbehaving_controller.py), once.

    In a fresh interpreter: after Python FMUs ran in this one, `import pythonfmu` finds the copy
    bundled in an FMU, which lacks the binaries the builder packs.
    """
    import subprocess
    import sys

    template = (Path(__file__).parent / "fmus" / "misbehaving_controller.py").read_text()
    built: dict[str, Path] = {}

    def make(module: str) -> Path:
        if module not in built:
            mode, cls = MISBEHAVING[module]
            dest = tmp_path_factory.mktemp(module)
            script = dest / "src" / f"{module}.py"
            script.parent.mkdir()
            script.write_text(template.replace('MODE = "crash"', f'MODE = "{mode}"')
                              .replace("MisbehavingController", cls))
            subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "--dest", str(dest)],
                           check=True, capture_output=True)
            built[module] = dest / f"{cls}.fmu"
        return built[module]

    return make


ROOT = Path(__file__).resolve().parent.parent
# What must never reach a user's terminal: glibc and sanitizer reports, Python fatal errors, tracebacks.
FATAL_MARKS = ("corrupted", "double free", "free(): ", "malloc(): ", "Fatal Python error", "AddressSanitizer",
               "runtime error:", "Segmentation fault", "Traceback (most recent call last)", "core dumped")


def assert_no_fatal_output(text: str) -> None:
    for mark in FATAL_MARKS:
        assert mark not in text, f"{mark!r} in the output:\n{text[-3000:]}"


@pytest.fixture(scope="session")
def pid_fmu(tmp_path_factory) -> Path:
    """The PID example of docs/controllers.md, built with pythonfmu in a fresh interpreter."""
    import subprocess
    import sys

    dest = tmp_path_factory.mktemp("pid")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(ROOT / "examples" / "pid_controller.py"),
                    "--dest", str(dest)], check=True, capture_output=True)
    return dest / "PidController.fmu"


@pytest.fixture
def scratch(tmp_path, build_dir):
    """A fresh directory with a copy of the scenarios, and the environment of a CLI child run there."""
    import os

    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    env = dict(os.environ, HFV_COSIM_BUILD_DIR=str(build_dir), PYTHONPATH=str(ROOT))
    env.pop("HFV_COSIM_DEBUG", None)
    return tmp_path, env
