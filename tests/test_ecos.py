"""ecos (ecospy) as an independent master: the plants equal FMPy's runs, the exported SSP our Jacobi run, bit for bit.

ecos counts time as a sum of steps and applies an SSP's parameter set only when one is named; the
exported SSP carries the system's values in the FMUs themselves (docs/plant.md), so none is named here.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from cosim.jobs.run import prepare

try:
    from ecospy import EcosSimulation, EcosSimulationStructure
except (ImportError, OSError) as exc:  # not installed, or its library lacks Debian's libtbb12
    pytest.skip(f"ecospy (pip install ecospy; Debian libtbb12) cannot be loaded: {exc}", allow_module_level=True)

STEP = 1e-3
STATES = ["V", "h", "gamma", "theta", "Q", "eta1", "eta2"]


def commands(k: int, phi0: float, de0: float) -> tuple[float, float]:
    """A varied elevator and fuel command, the same in both runs."""
    return phi0 + 0.002 * np.sin(0.003 * k), de0 + 1e-3 * np.sin(0.01 * k)


def fmpy_plant(fmu, steps: int) -> np.ndarray:
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    v3 = md.fmiVersion == "3.0"
    s = (FMU3Slave if v3 else FMU2Slave)(guid=md.guid, unzipDirectory=extract(str(fmu)),
                                         modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    get, set_ = (s.getFloat64, s.setFloat64) if v3 else (s.getReal, s.setReal)
    s.instantiate()
    if not v3:
        s.setupExperiment(startTime=0.0)
    s.enterInitializationMode(**({"startTime": 0.0} if v3 else {}))
    s.exitInitializationMode()
    phi0, de0 = get([vr["Phi"], vr["delta_e"]])
    rows = []
    for k in range(steps):
        set_([vr["Phi"], vr["delta_e"]], list(commands(k, phi0, de0)))
        s.doStep(k * STEP, STEP)
        rows.append(get([vr[n] for n in STATES]))
    s.terminate()
    s.freeInstance()
    return np.array(rows)


def ecos_plant(fmu, steps: int) -> np.ndarray:
    structure = EcosSimulationStructure()
    structure.add_model("plant", str(fmu))
    with EcosSimulation(STEP, structure=structure) as sim:
        sim.init()
        phi0, de0 = sim.get_real("plant::Phi"), sim.get_real("plant::delta_e")
        rows = []
        for k in range(steps):
            phi, de = commands(k, phi0, de0)
            sim.set_real("plant::Phi", phi)
            sim.set_real("plant::delta_e", de)
            sim.step()
            rows.append([sim.get_real(f"plant::{n}") for n in STATES])
    return np.array(rows)


@pytest.mark.parametrize("version", [2, 3])
def test_ecos_steps_the_plant_to_the_bits_of_fmpy(plant_fmus, version):
    """5 s at 1 ms with a varied command: every state at every step, to the last bit (FMI 2.0 and 3.0)."""
    steps = 5000
    assert np.array_equal(ecos_plant(plant_fmus[version], steps), fmpy_plant(plant_fmus[version], steps))


# States and the controller's outputs; not the plant's applied commands, which follow its inputs directly and
# which ecos has already updated to the next step's when it is read after a step.
COMPARED = ["plant.V", "plant.h", "plant.gamma", "plant.theta", "plant.Q", "plant.eta1", "plant.eta2",
            "reference.V_ref", "reference.h_ref", "controller.Phi", "controller.delta_e"]


@pytest.mark.parametrize("controller", ["lqr", "sacd", "sacd-improved"])
def test_ecos_runs_the_exported_ssp_to_the_bits_of_our_jacobi_run(controller, build_dir, tmp_path):
    """small-step over 20 s, exported by the command line and run by ecos as it comes: no parameter set named,
    the step ecos is told (its API takes it), the scheme ecos has (Jacobi). sacd-improved sets the controller's
    String parameter variant away from its default: the package carries it in the FMU copy alone (no binding)."""
    seconds = 20.0
    ssp = tmp_path / "small.ssp"
    out = subprocess.run([sys.executable, "-m", "cosim.cli", "export-ssp", "--scenario", "small-step",
                          "--controller", controller, "--out", str(ssp), "--build-dir", str(build_dir)],
                         capture_output=True, text=True, check=True).stdout
    assert "other tools run it with the Jacobi scheme" in out and "--scheme jacobi" in out
    sc, master = prepare("small-step", controller=controller, build_dir=build_dir)
    ours = master.run(seconds, sc.step, "jacobi", record_every=1)
    assert ours.status == "ok"
    with EcosSimulation(sc.step, str(ssp)) as sim:
        sim.init()
        rows = []
        for _ in range(int(round(seconds / sc.step))):
            sim.step()
            rows.append([sim.get_real(name.replace(".", "::")) for name in COMPARED])
    theirs = np.array(rows)
    mine = np.column_stack([ours.series(name)[1:] for name in COMPARED])
    assert np.array_equal(theirs, mine), {n: float(np.abs(theirs[:, i] - mine[:, i]).max())
                                          for i, n in enumerate(COMPARED)}
