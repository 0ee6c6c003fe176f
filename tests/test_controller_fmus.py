"""The reference and LQR Python FMUs: validation, bumpless start, bad input, saved state."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import zipfile

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from controller.contract import CONTRACT_INPUTS, CONTRACT_OUTPUTS
from plant_fmu.fmi2_ctypes import LogCapture


class Slave:
    def __init__(self, fmu, name, **params):
        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = LogCapture()
        self.dir = extract(str(fmu))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.log.callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        if params:
            self.set(**params)
        self.fmu.enterInitializationMode()

    def set(self, **values):
        self.fmu.setReal([self.vr[k] for k in values], list(values.values()))

    def get(self, *names):
        return self.fmu.getReal([self.vr[k] for k in names])


@pytest.mark.parametrize("name", ["reference_fmu", "lqr_fmu"])
def test_fmpy_validate_reports_no_problem(name, request):
    fmu = request.getfixturevalue(name)
    out = subprocess.run([sys.executable, "-m", "fmpy.command_line", "validate", str(fmu)],
                         capture_output=True, text=True)
    if out.returncode != 0 and "No module named" in out.stderr:
        out = subprocess.run(["fmpy", "validate", str(fmu)], capture_output=True, text=True)
    assert "No problems found" in out.stdout, out.stdout + out.stderr


def test_lqr_fmu_obeys_the_controller_contract(lqr_fmu):
    md = read_model_description(str(lqr_fmu))
    causality = {v.name: v.causality for v in md.modelVariables}
    assert all(causality.get(n) == "input" for n in CONTRACT_INPUTS)
    assert all(causality.get(n) == "output" for n in CONTRACT_OUTPUTS)


def test_lqr_gains_are_baked_in_as_parameters(lqr_fmu):
    md = read_model_description(str(lqr_fmu))
    design = json.loads(zipfile.ZipFile(lqr_fmu).read("resources/lqr_design.json"))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    for name, value in design["gains"].items():
        assert start[name] == pytest.approx(value, rel=1e-15)
    assert start["Phi_trim"] == pytest.approx(design["Phi_trim"], rel=1e-15)


def test_lqr_starts_bumpless_at_trim(lqr_fmu):
    s = Slave(lqr_fmu, "lqr")
    s.fmu.exitInitializationMode()
    trim = s.get("Phi_trim", "delta_e_trim", "theta_trim")
    assert s.get("Phi", "delta_e") == trim[:2]
    s.set(V=7700.0, h=85000.0, gamma=0.0, theta=trim[2], Q=0.0, V_ref=7700.0, h_ref=85000.0, h_ref_dot=0.0)
    s.fmu.doStep(0.0, 1e-3)
    assert s.get("Phi", "delta_e") == pytest.approx(trim[:2], abs=1e-15)


def test_non_finite_measurement_discards_the_step_with_a_reason(lqr_fmu):
    s = Slave(lqr_fmu, "lqr-nan")
    s.fmu.exitInitializationMode()
    s.set(V=7700.0, h=math.nan, V_ref=7700.0, h_ref=85000.0)
    status = s.fmu.dll.fmi2DoStep(s.fmu.component, 0.0, 1e-3, 1)
    assert status == 2  # fmi2Discard
    assert "non-finite input h" in s.log.last()
    assert all(math.isfinite(v) for v in s.get("Phi", "delta_e"))


def test_invalid_gain_is_refused_at_initialization(lqr_fmu):
    s = Slave(lqr_fmu, "lqr-bad", K_Phi_V=math.inf)
    status = s.fmu.dll.fmi2ExitInitializationMode(s.fmu.component)
    assert status >= 3
    assert any("K_Phi_V" in r.message for r in s.log.records)


def test_invalid_prefilter_is_refused_at_initialization(reference_fmu):
    s = Slave(reference_fmu, "ref-bad", omega_f=0.0)
    status = s.fmu.dll.fmi2ExitInitializationMode(s.fmu.component)
    assert status >= 3
    assert any("omega_f" in r.message for r in s.log.records)


def test_reference_outputs_the_filtered_command(reference_fmu):
    s = Slave(reference_fmu, "ref", V_step1_time=0.0, V_step1_value=7800.0)
    s.fmu.exitInitializationMode()
    assert s.get("V_ref", "V_ref_dot", "V_ref_ddot") == pytest.approx([7700.0, 0.0, 0.03**2 * 100.0])
    for k in range(1000):
        s.fmu.doStep(k * 1e-3, 1e-3)
    V, dV, _ = s.get("V_ref", "V_ref_dot", "V_ref_ddot")
    assert 7700.0 < V < 7700.1 and 0.08 < dV < 0.1
    assert s.get("h_ref", "h_ref_dot") == [85000.0, 0.0]


@pytest.mark.parametrize("name", ["reference_fmu", "lqr_fmu"])
def test_saved_state_includes_the_hidden_law_state(name, request):
    fmu = request.getfixturevalue(name)
    params = {} if name == "lqr_fmu" else dict(V_step1_time=0.0, V_step1_value=7800.0)
    s = Slave(fmu, "state", **params)
    s.fmu.exitInitializationMode()
    if name == "lqr_fmu":
        s.set(V=7690.0, h=85010.0, theta=0.03, V_ref=7700.0, h_ref=85000.0)
        watch = ("Phi", "delta_e", "int_V", "int_h")
    else:
        watch = ("V_ref", "V_ref_dot", "V_ref_ddot")
    for k in range(10):
        s.fmu.doStep(k * 1e-3, 1e-3)
    state = s.fmu.getFMUstate()
    for k in range(10, 20):
        s.fmu.doStep(k * 1e-3, 1e-3)
    first = s.get(*watch)
    s.fmu.setFMUstate(state)
    for k in range(10, 20):
        s.fmu.doStep(k * 1e-3, 1e-3)
    assert s.get(*watch) == first


def test_a_relative_build_directory_is_the_callers(tmp_path, monkeypatch):
    from controller.build import build_reference

    monkeypatch.chdir(tmp_path)  # not the project directory, where the builder's child process runs
    fmu = build_reference("rel/fmus")
    assert fmu == __import__("pathlib").Path("rel/fmus/HfvReference.fmu")
    assert (tmp_path / "rel" / "fmus" / "HfvReference.fmu").is_file()


@pytest.mark.parametrize("name", ["sacd_fmu", "lqr_fmu"])
def test_controller_inputs_start_at_the_trim_and_parameters_at_their_baked_values(name, request):
    fmu = request.getfixturevalue(name)
    md = read_model_description(str(fmu))
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None and v.type == "Real"}
    assert start["V"] == start["V_ref"] == pytest.approx(7700.0) and start["h"] == start["h_ref"] == 85000.0
    assert start["theta"] == pytest.approx(math.radians(1.645904), rel=1e-6) and start["gamma"] == start["Q"] == 0
    baked = json.loads(next(zipfile.ZipFile(fmu).read(n) for n in zipfile.ZipFile(fmu).namelist()
                            if n.startswith("resources/") and n.endswith(".json")))
    # pythonfmu writes start values with 16 significant digits; the FMU itself reads the baked file.
    assert start["Phi_trim"] == pytest.approx(baked["Phi_trim"], rel=1e-15)
    assert start["delta_e_trim"] == pytest.approx(baked["delta_e_trim"], rel=1e-15)


@pytest.mark.parametrize("name", ["sacd_fmu", "lqr_fmu"])
def test_a_controller_stepped_alone_from_its_start_values_flies_trim(name, request):
    """What an importer that steps before it connects sees: no Discard at t = 0, the trim commands."""
    from fmpy import simulate_fmu

    fmu = request.getfixturevalue(name)
    result = simulate_fmu(str(fmu), stop_time=0.01, output_interval=0.001, output=["Phi", "delta_e"])
    assert result["Phi"][-1] == pytest.approx(0.26806, abs=1e-4)
    assert result["delta_e"][-1] == pytest.approx(math.radians(12.543145), abs=1e-4)
