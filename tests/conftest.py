"""Session fixtures: the real plant FMU, built once from this checkout.

The suite runs on every core (pytest-xdist: `-n auto` in the README's test command and .ci/run).
What is expensive to make (the FMUs, the misbehaving fixtures, the shared nominal runs) is made once per test run by the
first worker that asks, under a file lock, and shared read-only with the others (`shared_dir`).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pickle
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Model, FMU3Slave

import cosim.engine.fmu_library  # noqa: F401  (releases pythonfmu libraries in order at exit: clean pytest exit)
from plant_fmu.fmi2_ctypes import LogCapture
from plant_fmu.build import FMI_VERSIONS, FMU_NAMES, NATIVE_MODELS, build
from plant_fmu.reference_variables import REFERENCE


@contextlib.contextmanager
def shared_dir(tmp_path_factory, name: str):
    """(directory, ready) of something every worker of this test run shares: ready is False for the
    one worker that must make it, which it does inside the block while the others wait on the lock.
    A block that fails leaves it unmade, for the next worker to try (and fail) again."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # the run's directory, above each worker's own
    d = base / f"shared-{name}"
    with open(base / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = d / ".made"
        ready = done.exists()
        if not ready:
            shutil.rmtree(d, ignore_errors=True)
            d.mkdir()
        yield d, ready
        if not ready:
            done.touch()


@pytest.fixture(scope="session")
def plant_fmu(tmp_path_factory) -> Path:
    """HfvPlant.fmu built by the project's builder (once per test run, see shared_dir)."""
    with shared_dir(tmp_path_factory, "fmus") as (d, ready):
        return d / FMU_NAMES[2] if ready else build(d)


@pytest.fixture(scope="session")
def plant_fmus(plant_fmu) -> dict[int, Path]:
    """The plant FMUs by FMI version (the builder writes both side by side)."""
    return {version: plant_fmu.parent / name for version, name in FMU_NAMES.items()}


@pytest.fixture(scope="session", params=FMI_VERSIONS, ids=lambda v: f"fmi{v}")
def any_plant_fmu(request, plant_fmus) -> Path:
    """Each plant FMU in turn: a test that takes it runs on FMI 2.0 and on FMI 3.0."""
    return plant_fmus[request.param]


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
    """An FMPy instance of the plant (FMI 2.0 or 3.0) with a log that keeps the FMU's messages.

    The methods are the same for both standards, so that one test runs on either FMU.
    """

    def __init__(self, md, unzip_dir, kind: str, name: str, start: dict[str, float] | None = None):
        self.version = int(md.fmiVersion[0])
        classes = {2: (FMU2Slave, FMU2Model), 3: (FMU3Slave, FMU3Model)}[self.version]
        cls = classes[0] if kind == "cs" else classes[1]
        ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: {"Float64": "Real", "Int32": "Integer"}.get(v.type, v.type) for v in md.modelVariables}
        self.log = LogCapture()
        token = md.guid if self.version == 2 else md.instantiationToken
        self.fmu = cls(guid=token, unzipDirectory=str(unzip_dir), modelIdentifier=ident, instanceName=name)
        if self.version == 2:
            self.fmu.instantiate(callbacks=self.log.callbacks)
            self.fmu.setupExperiment(startTime=0.0)
            self._real, self._int = (self.fmu.getReal, self.fmu.setReal), (self.fmu.getInteger, self.fmu.setInteger)
        else:
            self.fmu.instantiate(logMessage=self.log.fmi3_callback)
            self._real, self._int = (self.fmu.getFloat64, self.fmu.setFloat64), (self.fmu.getInt32, self.fmu.setInt32)
        if start:
            self.set(**start)
        if self.version == 2:
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def set(self, **values: float) -> None:
        reals = {k: v for k, v in values.items() if self.type[k] == "Real"}
        ints = {k: v for k, v in values.items() if self.type[k] == "Integer"}
        if reals:
            self._real[1]([self.vr[k] for k in reals], list(reals.values()))
        if ints:
            self._int[1]([self.vr[k] for k in ints], list(ints.values()))

    def get(self, *names: str) -> list[float]:
        return list(self._real[0]([self.vr[k] for k in names]))

    def get_int(self, *names: str) -> list[int]:
        return list(self._int[0]([self.vr[k] for k in names]))

    def do_step(self, t: float, h: float) -> None:
        """One communication step (FMPy raises above Warning)."""
        self.fmu.doStep(t, h)

    def save(self):
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def restore(self, state) -> None:
        (self.fmu.setFMUstate if self.version == 2 else self.fmu.setFMUState)(state)

    def free_state(self, state) -> None:
        (self.fmu.freeFMUstate if self.version == 2 else self.fmu.freeFMUState)(state)

    def serialize(self, state) -> bytes:
        return (self.fmu.serializeFMUstate if self.version == 2 else self.fmu.serializeFMUState)(state)

    def deserialize(self, blob: bytes):
        return (self.fmu.deSerializeFMUstate if self.version == 2 else self.fmu.deserializeFMUState)(blob)

    def to_continuous_time(self) -> None:
        """Model exchange: leave the initial event mode."""
        (self.fmu.newDiscreteStates if self.version == 2 else self.fmu.updateDiscreteStates)()
        self.fmu.enterContinuousTimeMode()

    def derivatives(self, dx, n: int) -> None:
        (self.fmu.getDerivatives if self.version == 2 else self.fmu.getContinuousStateDerivatives)(dx, n)

    def free(self) -> None:
        self.fmu.freeInstance()


@pytest.fixture(scope="session")
def plant_unzipped(plant_fmus, tmp_path_factory) -> dict[int, tuple]:
    """Each plant FMU's model description and unzipped folder, by FMI version."""
    return {v: (read_model_description(str(f)), Path(extract(str(f), str(tmp_path_factory.mktemp(f"fmi{v}")))))
            for v, f in plant_fmus.items()}


@pytest.fixture(params=FMI_VERSIONS, ids=lambda v: f"fmi{v}")
def make_instance(request, plant_unzipped):
    """Factory of initialized plant instances ('cs' or 'me'), freed after the test; each test runs on both FMUs."""
    md, unzip_dir = plant_unzipped[request.param]
    made: list[Instance] = []

    def make(kind: str = "cs", name: str = "plant", **start: float) -> Instance:
        inst = Instance(md, unzip_dir, kind, name, start)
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

    with shared_dir(tmp_path_factory, "build") as (d, ready):
        if not ready:
            for name in [n for model in NATIVE_MODELS for n in model.fmu_names.values()]:
                shutil.copyfile(plant_fmu.parent / name, d / name)
            (d / f".{MODEL_NAME}.digest").write_text(inputs_digest())
            catalog.reference(d)
            catalog.reference(d, native=False)
            catalog.controller("lqr", d)
            catalog.controller("sacd", d)
            catalog.controller("nbc", d)
    return d


@pytest.fixture(scope="session")
def reference_fmu(build_dir) -> Path:
    """The pythonfmu reference generator (the native one is beside it, reference_native_fmus)."""
    return build_dir / "HfvReference.fmu"


@pytest.fixture(scope="session")
def reference_native_fmus(plant_fmu) -> dict[int, Path]:
    """The native reference generator's FMUs by FMI version (built with the plant)."""
    return {v: plant_fmu.parent / name for v, name in REFERENCE.fmu_names.items()}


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
        with shared_dir(tmp_path_factory, f"nominal-{scheme}") as (out, ready):
            if not ready:
                result = run_scenario("nominal", out, controller="lqr", scheme=scheme, build_dir=build_dir)
                (out / "result.pickle").write_bytes(pickle.dumps(result))
            runs[scheme] = (pickle.loads((out / "result.pickle").read_bytes()), out)
    return runs


MISBEHAVING = {"hfv_test_crashing_controller": ("crash", "CrashingController"),
               "hfv_test_discarding_controller": ("discard", "DiscardingController"),
               "hfv_test_hanging_controller": ("hang", "HangingController"),
               "hfv_test_half_controller": ("half", "HalfController"),
               "hfv_test_segv_controller": ("segv", "SegvController"),
               "hfv_test_abort_init_controller": ("abort-init", "AbortInitController"),
               "hfv_test_exit0_controller": ("exit0", "Exit0Controller"),
               "hfv_test_spin_controller": ("spin", "SpinController"),
               "hfv_test_leak_controller": ("leak", "LeakController"),
               "hfv_test_nan_controller": ("nan", "NanController"),
               "hfv_test_raise_controller": ("raise", "RaiseController"),
               "hfv_test_sigbus_controller": ("sigbus", "SigbusController"),
               "hfv_test_stall_controller": ("stall", "StallController"),
               "hfv_test_slow_controller": ("slow", "SlowController")}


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
            with shared_dir(tmp_path_factory, module) as (dest, ready):
                if not ready:
                    script = dest / "src" / f"{module}.py"
                    script.parent.mkdir()
                    script.write_text(template.replace('MODE = "crash"', f'MODE = "{mode}"')
                                      .replace("MisbehavingController", cls))
                    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "--dest",
                                    str(dest)], check=True, capture_output=True)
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

    with shared_dir(tmp_path_factory, "pid") as (dest, ready):
        if not ready:
            subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f",
                            str(ROOT / "examples" / "pid_controller.py"), "--dest", str(dest)],
                           check=True, capture_output=True)
    return dest / "PidController.fmu"


@pytest.fixture
def scratch(tmp_path, build_dir):
    """A fresh directory with a copy of the scenarios, and the environment of a CLI child run there."""
    import os

    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    env = dict(os.environ, HFV_COSIM_BUILD_DIR=str(build_dir), PYTHONPATH=str(ROOT))
    env.pop("HFV_COSIM_DEBUG", None)
    return tmp_path, env


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_loopback_cluster(cwd: Path, workers: int = 2, env: dict | None = None):
    """A Dask scheduler and workers as separate processes on loopback, as on separate machines: (address, procs)."""
    import subprocess
    import sys
    import time

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, cwd=cwd)]
    time.sleep(2.0)
    procs += [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                "--no-nanny", "--no-dashboard", "--local-directory", str(cwd / f"w{i}")],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=cwd, env=env)
              for i in range(workers)]
    from dask.distributed import Client  # heavy: imported on use

    with Client(address, timeout="30s") as c:
        c.wait_for_workers(workers, timeout=60)
    return address, procs


@dataclass
class Cluster:
    address: str
    tmp: Path  # the workers' temporary directory


@pytest.fixture(scope="session")
def shared_cluster(tmp_path_factory):
    """One loopback Dask cluster for the tests that only send work to it (campaigns and margin trials); its
    workers have a temporary directory of their own, so a test can see what they leave there."""
    tmp = tmp_path_factory.mktemp("cluster-tmp")
    env = dict(os.environ, TMPDIR=str(tmp), PYTHONPATH=str(ROOT))  # the checkout under test, whatever is installed
    address, procs = start_loopback_cluster(tmp_path_factory.mktemp("cluster"), env=env)
    yield Cluster(address, tmp)
    for p in procs:
        p.kill()
        p.wait()
