"""SacdController.fmu: validation, contract, bumpless start, bad input, saved state, a clean environment."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
import zipfile

import pytest
from fmpy import read_model_description

from controller.contract import CONTRACT_INPUTS, CONTRACT_OUTPUTS
from controller.sacd_params import parameter_fields

from .test_controller_fmus import Slave

INTERNALS = ("Phi_s Phi_opt delta_s delta_opt AV AZ1 AZ2 AZ3 phiV phig phiQ gamma_d theta_d Q_d").split()
AT_TRIM = dict(V=7700.0, h=85000.0, gamma=0.0, theta=0.0287, Q=0.0, V_ref=7700.0, h_ref=85000.0)


def test_fmpy_validate_reports_no_problem(sacd_fmu):
    out = subprocess.run(["fmpy", "validate", str(sacd_fmu)], capture_output=True, text=True)
    assert "No problems found" in out.stdout, out.stdout + out.stderr


def test_variables_are_the_contract_the_internals_and_every_law_parameter(sacd_fmu):
    md = read_model_description(str(sacd_fmu))
    by = {}
    for v in md.modelVariables:
        by.setdefault(v.causality, []).append(v.name)
    assert by["input"] == list(CONTRACT_INPUTS)
    assert by["output"] == list(CONTRACT_OUTPUTS) + INTERNALS
    assert by["parameter"] == [name for name, *_ in parameter_fields()]


def test_trim_and_effectiveness_come_from_the_plant(sacd_fmu, plant_fmu):
    from controller.build import sacd_defaults

    md = read_model_description(str(sacd_fmu))
    start = {v.name: v.start for v in md.modelVariables}
    defaults = sacd_defaults(plant_fmu)
    for name, value in [*defaults.pop("input_starts").items(), *defaults.items()]:
        assert float(start[name]) == pytest.approx(value, rel=1e-14), name
    assert float(start["b_V"]) == pytest.approx(24.7, abs=0.05)


@pytest.mark.parametrize("variant", ["paper", "improved"])
def test_first_commands_are_the_trim_inputs(sacd_fmu, variant):
    s = Slave(sacd_fmu, f"sacd-{variant}")
    s.fmu.setString([s.vr["variant"]], [variant])
    s.fmu.exitInitializationMode()
    trim = s.get("Phi_trim", "delta_e_trim")
    assert s.get("Phi", "delta_e") == trim
    s.set(**AT_TRIM)
    s.fmu.doStep(0.0, 1e-3)
    assert s.get("Phi", "delta_e") == pytest.approx(trim, abs=1e-15)


def test_non_finite_measurement_discards_with_a_reason(sacd_fmu):
    s = Slave(sacd_fmu, "sacd-nan")
    s.fmu.exitInitializationMode()
    s.set(**AT_TRIM)
    s.set(Q=math.inf)
    assert s.fmu.dll.fmi2DoStep(s.fmu.component, 0.0, 1e-3, 1) == 2
    assert "non-finite input Q" in s.log.last()
    assert all(math.isfinite(v) for v in s.get("Phi", "delta_e"))


def test_a_frame_of_zero_is_refused(sacd_fmu):
    s = Slave(sacd_fmu, "sacd-zero")
    s.fmu.exitInitializationMode()
    s.set(**AT_TRIM)
    assert s.fmu.dll.fmi2DoStep(s.fmu.component, 0.0, 0.0, 1) >= 2
    assert "step size must be positive" in s.log.last()


@pytest.mark.parametrize("name, value", [("kV1", 0.0), ("rV", 0.0), ("rh3", -1.0), ("kQ1", -45.0)])
def test_invalid_parameters_are_refused_at_initialization(sacd_fmu, name, value):
    s = Slave(sacd_fmu, f"sacd-bad-{name}", **{name: value})
    assert s.fmu.dll.fmi2ExitInitializationMode(s.fmu.component) >= 3
    assert any(f"SACD parameter {name} = " in r.message for r in s.log.records)


def test_an_unknown_variant_is_refused_at_initialization(sacd_fmu):
    s = Slave(sacd_fmu, "sacd-bad-variant")
    s.fmu.setString([s.vr["variant"]], ["best"])
    assert s.fmu.dll.fmi2ExitInitializationMode(s.fmu.component) >= 3
    assert any("variant = 'best' is not one of paper, improved" in r.message for r in s.log.records)


def stepped_off_trim(fmu, name: str, steps: int = 10) -> Slave:
    """A SACD FMU initialized, set 1 ft/s and 2 ft off trim and stepped `steps` frames of 1 ms."""
    s = Slave(fmu, name)
    s.fmu.exitInitializationMode()
    s.set(**AT_TRIM)
    s.set(V=7699.0, h=85002.0)
    for k in range(steps):
        s.fmu.doStep(k * 1e-3, 1e-3)
    return s


def test_saved_state_holds_the_hidden_law_state(sacd_fmu):
    s = stepped_off_trim(sacd_fmu, "sacd-state")
    state = s.fmu.getFMUstate()
    for k in range(10, 30):
        s.fmu.doStep(k * 1e-3, 1e-3)
    first = s.get("Phi", "delta_e", "AV", "theta_d", "phiQ")
    s.fmu.setFMUstate(state)
    for k in range(10, 30):
        s.fmu.doStep(k * 1e-3, 1e-3)
    assert s.get("Phi", "delta_e", "AV", "theta_d", "phiQ") == first


def test_module_names_inside_the_fmu_are_its_own(sacd_fmu, lqr_fmu):
    def top_modules(fmu):
        names = zipfile.ZipFile(fmu).namelist()
        return {n.split("/")[1].removesuffix(".py") for n in names if n.startswith("resources/") and n.count("/") >= 1}

    sacd, lqr = top_modules(sacd_fmu), top_modules(lqr_fmu)
    assert "hfv_sacd_fmu" in sacd and "controller" not in sacd
    shared = (sacd & lqr) - {"pythonfmu", "slavemodule.txt"}
    assert all(n.startswith("hfv_laws_") for n in shared)  # the laws, named by their content hash


DRIVER = textwrap.dedent('''
    """Drive an FMI 2.0 co-simulation FMU with ctypes only (no FMPy, no hfv-cosim)."""
    import ctypes, sys, zipfile, tempfile, pathlib, xml.etree.ElementTree as ET
    fmu, = sys.argv[1:]
    for mod in ("controller", "fmpy", "cosim", "numpy"):
        try:
            __import__(mod)
            sys.exit(f"{mod} is importable: not a clean environment")
        except ImportError:
            pass
    d = pathlib.Path(tempfile.mkdtemp())
    zipfile.ZipFile(fmu).extractall(d)
    md = ET.parse(d / "modelDescription.xml").getroot()
    ident = md.find("CoSimulation").get("modelIdentifier")
    vr = {v.get("name"): int(v.get("valueReference")) for v in md.iter("ScalarVariable")}
    lib = ctypes.CDLL(str(d / "binaries" / "linux64" / (ident + ".so")))
    LOG = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
    ALLOC = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
    FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
    libc = ctypes.CDLL(None)
    libc.calloc.restype = ctypes.c_void_p
    libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    class CB(ctypes.Structure):
        _fields_ = [("logger", LOG), ("alloc", ALLOC), ("free", FREE), ("step", ctypes.c_void_p), ("env", ctypes.c_void_p)]
    messages = []
    cb = CB(LOG(lambda e, i, s, c, m: messages.append(m)), ALLOC(lambda n, s: libc.calloc(n, s)),
            FREE(lambda p: libc.free(p)), None, None)
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                    ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    c = lib.fmi2Instantiate(b"sacd", 1, md.get("guid").encode(), (d / "resources").as_uri().encode(),
                            ctypes.byref(cb), 0, 1)
    assert c, messages
    for name in ("fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
                 "fmi2DoStep", "fmi2SetReal", "fmi2GetReal", "fmi2Terminate", "fmi2FreeInstance"):
        getattr(lib, name).argtypes = None
    lib.fmi2SetupExperiment.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                                        ctypes.c_int, ctypes.c_double]
    lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    for f in (lib.fmi2EnterInitializationMode, lib.fmi2ExitInitializationMode, lib.fmi2Terminate):
        f.argtypes = [ctypes.c_void_p]
    lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
    assert lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) == 0, messages
    assert lib.fmi2EnterInitializationMode(c) == 0, messages
    assert lib.fmi2ExitInitializationMode(c) == 0, messages
    names = ["V", "h", "gamma", "theta", "Q", "V_ref", "h_ref"]
    vals = [7700.0, 85000.0, 0.0, 0.0287, 0.0, 7700.0, 85000.0]
    vrs = (ctypes.c_uint * len(names))(*[vr[n] for n in names])
    buf = (ctypes.c_double * len(names))(*vals)
    out_vr = (ctypes.c_uint * 4)(vr["Phi"], vr["delta_e"], vr["Phi_trim"], vr["delta_e_trim"])
    out = (ctypes.c_double * 4)()
    for k in range(100):
        assert lib.fmi2SetReal(ctypes.c_void_p(c), vrs, ctypes.c_size_t(len(names)), buf) == 0, messages
        assert lib.fmi2DoStep(c, k * 1e-3, 1e-3, 1) == 0, messages
    assert lib.fmi2GetReal(ctypes.c_void_p(c), out_vr, ctypes.c_size_t(4), out) == 0, messages
    lib.fmi2Terminate(c)
    lib.fmi2FreeInstance(c)
    print("commands", out[0], out[1], "trim", out[2], out[3])
''')


def test_fmu_runs_in_a_clean_virtual_environment(sacd_fmu, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    driver = tmp_path / "drive.py"
    driver.write_text(DRIVER)
    out = subprocess.run([str(venv / "bin" / "python"), "-I", str(driver), str(sacd_fmu)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    _, phi, de, _, phi_t, de_t = out.stdout.split()
    assert abs(float(phi) - float(phi_t)) < 0.01 and abs(float(de) - float(de_t)) < 0.01


def test_a_non_positive_velocity_discards_with_a_reason(sacd_fmu):
    s = Slave(sacd_fmu, "sacd-v0")
    s.fmu.exitInitializationMode()
    s.set(**AT_TRIM)
    s.set(V=0.0)
    assert s.fmu.dll.fmi2DoStep(s.fmu.component, 0.0, 1e-3, 1) == 2
    assert "the laws need a positive velocity" in s.log.last()


def test_the_restored_state_gives_back_the_internals_of_its_moment(sacd_fmu):
    # Internals are read from the law when asked; after a restore they are those saved, not the latest.
    s = stepped_off_trim(sacd_fmu, "sacd-internals")
    names = ("Phi_s", "Phi_opt", "delta_s", "delta_opt", "AV", "AZ1", "AZ2", "AZ3", "phiV", "phig", "phiQ",
             "gamma_d", "theta_d", "Q_d")
    saved, state = s.get(*names), s.fmu.getFMUstate()
    s.set(V=7650.0)
    for k in range(10, 20):
        s.fmu.doStep(k * 1e-3, 1e-3)
    assert s.get(*names) != saved
    s.fmu.setFMUstate(state)
    assert s.get(*names) == saved


def test_inputs_set_one_by_one_in_any_order_act_as_set_together(sacd_fmu):
    together, alone = Slave(sacd_fmu, "sacd-together"), Slave(sacd_fmu, "sacd-alone")
    sample = dict(AT_TRIM, V=7701.5, h=84990.0, gamma=0.001, Q=-0.002, V_ref_dot=0.1, h_ref_dot=0.5, h_ref_ddot=0.01)
    for s in (together, alone):
        s.fmu.exitInitializationMode()
    together.set(**sample)
    for name in reversed(CONTRACT_INPUTS):
        alone.set(**{name: sample[name]})
    for s in (together, alone):
        s.fmu.doStep(0.0, 1e-3)
    assert alone.get("delta_e", "Phi", "AV", "V", "h_ref") == together.get("delta_e", "Phi", "AV", "V", "h_ref")
    assert alone.get("kV1") == [10.0] and alone.get("V") == [7701.5]


def test_a_value_reference_that_is_not_a_real_is_refused(sacd_fmu):
    # pythonfmu turns the TypeError into fmi2Fatal: the instance is not used again.
    for call in ("getReal", "setReal"):
        s = Slave(sacd_fmu, f"sacd-{call}")
        s.fmu.exitInitializationMode()
        variant = next(v.valueReference for v in s.md.modelVariables if v.name == "variant")
        with pytest.raises(Exception, match="status 4"):
            s.fmu.getReal([variant]) if call == "getReal" else s.fmu.setReal([variant], [1.0])
        assert any("valueReference=" in r.message and "is not of type Real" in r.message for r in s.log.records)


def test_a_saved_state_restores_the_same_way_twice(sacd_fmu):
    s = stepped_off_trim(sacd_fmu, "sacd-twice")
    state = s.fmu.getFMUstate()
    names = ("Phi", "delta_e", "AV", "Phi_s", "theta_d")
    runs = []
    for _ in range(2):
        s.fmu.setFMUstate(state)
        restored = s.get(*names)
        for k in range(10, 30):
            s.fmu.doStep(k * 1e-3, 1e-3)
        runs.append((restored, s.get(*names)))
    assert runs[0] == runs[1]
