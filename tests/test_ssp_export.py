"""What the exported SSP carries so that other tools reproduce the run without hand-setting, and the
start-values file by which this project's FMUs take the system's values into any importer."""

from __future__ import annotations

import io
import re
import struct
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.start_values import START_VALUES_FILE, format_start_values, parse_start_values
from cosim.jobs.run import prepare
from cosim.jobs.ssp import README, bound_copy, export_ssp
from plant_fmu.fmi2_ctypes import LogCapture

from .conftest import ROOT

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
      "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"}


@pytest.fixture(scope="module")
def exported(build_dir, tmp_path_factory):
    sc, master = prepare("small-step", controller="sacd-improved", build_dir=build_dir)
    ssp = export_ssp(master, tmp_path_factory.mktemp("ssp") / "small.ssp", sc.name, 0.0, 20.0, sc.step)
    return sc, master, ssp


def test_the_ssd_gives_the_step_to_omsimulator_and_libcosim_and_the_stop_time_to_both(exported):
    sc, _, ssp = exported
    text = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    root = ET.fromstring(text)
    master = root.find("ssd:System/ssd:Annotations/ssc:Annotation[@type='org.openmodelica']/oms:Annotations/"
                       "oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == sc.step
    experiment = root.find("ssd:DefaultExperiment", NS)
    assert float(experiment.get("stopTime")) == 20.0 and float(experiment.get("startTime")) == 0.0
    osp = experiment.find("ssd:Annotations/ssc:Annotation[@type='com.opensimulationplatform']/osp:Algorithm/"
                          "osp:FixedStepAlgorithm", NS)
    assert float(osp.get("baseStepSize")) == sc.step
    # OMSimulator matches the prefixed names literally: these prefixes, and no annotation where it refuses one.
    assert "<ssd:Annotations>" in text and "<oms:FixedStepMaster " in text
    assert root.find("ssd:Annotations", NS) is None
    assert not root.findall("ssd:System/ssd:Elements/ssd:Component/ssd:Annotations", NS)


def test_the_package_says_that_other_tools_run_jacobi_and_how_to_compare(exported):
    readme = zipfile.ZipFile(exported[2]).read(README).decode()
    assert "Jacobi" in readme and "hfv-cosim run --scheme jacobi" in readme
    assert "bound into the copies of reference, controller" in readme


def test_every_parameter_is_bound_in_the_ssd_and_in_the_fmu_copy_that_takes_it(exported):
    """Inline in the ParameterBindings (OMSimulator, libcosim) and, for this project's FMUs, in the copy itself:
    its modelDescription's start values and the start-values file its binary reads."""
    _, master, ssp = exported
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        for comp in master.system.components:
            element = root.find(f"ssd:System/ssd:Elements/ssd:Component[@name='{comp.name}']", NS)
            inline = {p.get("name"): p[0].get("value") for p in element.iterfind(".//ssv:Parameter", NS)}
            assert set(inline) == set(comp.parameters), comp.name
            if not comp.parameters:
                continue
            with zipfile.ZipFile(io.BytesIO(z.read(element.get("source")))) as fmu:
                bound = parse_start_values(fmu.read(f"resources/{START_VALUES_FILE}").decode())
                starts = {v.get("name"): (v[0] if v.tag == "ScalarVariable" else v).get("start")
                          for v in ET.fromstring(fmu.read("modelDescription.xml")).find("ModelVariables")}
            assert bound == comp.parameters, comp.name
            for name, value in comp.parameters.items():
                assert starts[name] == (repr(float(value)) if isinstance(value, float) else str(value)), name
    assert master.fmus["controller"].parameters.get("variant") == "improved"  # a String too


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,12}", fullmatch=True),
                       st.one_of(st.tuples(st.just("Real"), st.floats(allow_nan=False, allow_infinity=False)),
                                 st.tuples(st.just("Integer"), st.integers(-2**31, 2**31 - 1)),
                                 st.tuples(st.just("Boolean"), st.booleans()),
                                 st.tuples(st.just("String"), st.from_regex(r"[^\n\r]*", fullmatch=True))),
                       max_size=8))
def test_the_start_values_file_gives_back_every_value_to_the_bit(values):
    parsed = parse_start_values(format_start_values(values))
    assert set(parsed) == set(values)
    for name, (kind, value) in values.items():
        if kind == "Real":
            assert struct.pack("<d", parsed[name]) == struct.pack("<d", value)  # -0.0 included
        else:
            assert parsed[name] == value and type(parsed[name]) is type(value)


def _instantiate(fmu: Path, names: list[str], where: Path | None = None) -> tuple[list[float] | None, str]:
    """Instantiate an FMU (FMI 2 or 3), unpacked where told, and read these variables, or None and the logged
    message if it refuses."""
    md = read_model_description(str(fmu))
    v3 = md.fmiVersion == "3.0"
    log = LogCapture()
    s = (FMU3Slave if v3 else FMU2Slave)(guid=md.guid, unzipDirectory=extract(str(fmu), where),
                                         modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    try:
        s.instantiate(logMessage=log.fmi3_callback) if v3 else s.instantiate(callbacks=log.callbacks)
    except Exception:
        s.freeLibrary()
        return None, log.last(1)
    if not v3:
        s.setupExperiment(startTime=0.0)
    s.enterInitializationMode(**({"startTime": 0.0} if v3 else {}))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    values = list((s.getFloat64 if v3 else s.getReal)([vr[n] for n in names]))
    s.exitInitializationMode()
    s.terminate()
    s.freeInstance()
    return values, ""


@pytest.mark.parametrize("version", [2, 3])
def test_a_native_fmu_takes_its_bound_start_values_at_instantiation(build_dir, tmp_path, version):
    """The binary reads the file from its resources (FMI 2: a file: URI; FMI 3: a path), to the bit."""
    name = "HfvReferenceNative.fmu" if version == 2 else "HfvReferenceNative-fmi3.fmu"
    odd = 0.1 + 0.2  # not a short decimal: the bits must come through
    copy = tmp_path / name
    copy.write_bytes(bound_copy(build_dir / name, {"V_step1_time": ("Real", odd), "V_init": ("Real", 7650.0)}))
    values, _ = _instantiate(copy, ["V_step1_time", "V_init", "V_ref"])
    assert values == [odd, 7650.0, 7650.0]  # and what follows from them: the reference starts at V_init
    assert _instantiate(build_dir / name, ["V_init"])[0] == [7700.0]  # the original keeps its own
    # A folder whose name holds what would be a URI escape: FMI 3 passes a path, FMI 2 a URI that escapes it.
    odd_folder = tmp_path / "100%41 x é"
    assert _instantiate(copy, ["V_init"], odd_folder)[0] == [7650.0]


@pytest.mark.parametrize("text, message", [
    ("V_init f64 40be7800\n", "f64 40be7800 is not a value of V_init"),
    ("V_ref f64 40be780000000000\n", "V_ref is not a parameter of this FMU"),
    ("nothing i32 3\n", "nothing is not a parameter of this FMU"),
    ("V_init\n", "line 1: expected NAME KIND VALUE"),
    ("# fine\nV_init f64 7ff0000000000000\n", "line 2: f64 7ff0000000000000 is not a value of V_init"),
    ("V_init f64 0x3ff00000000000\n", "f64 0x3ff00000000000 is not a value of V_init"),
    ("V_init i32 7700\n", "i32 7700 is not a value of V_init"),
    ("V_init f64 " + "4" * 2000 + "\n", "line 1: longer than"),
])
def test_a_wrong_start_values_file_is_refused_at_instantiation_with_a_message(build_dir, tmp_path, text, message):
    copy = tmp_path / "HfvReferenceNative.fmu"
    with zipfile.ZipFile(build_dir / "HfvReferenceNative.fmu") as src, zipfile.ZipFile(copy, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr(f"resources/{START_VALUES_FILE}", text)
    values, logged = _instantiate(copy, ["V_init"])
    assert values is None and message in logged


def test_the_native_reader_and_the_python_writer_name_the_same_file():
    header = (ROOT / "plant_fmu" / "c" / "instance.h").read_text()
    assert re.search(r'#define START_VALUES_FILE "([^"]+)"', header)[1] == START_VALUES_FILE


def test_a_python_fmu_takes_its_bound_start_values_at_instantiation(build_dir, tmp_path):
    copy = tmp_path / "SacdController.fmu"
    copy.write_bytes(bound_copy(build_dir / "SacdController.fmu", {"kh1": ("Real", 2.75)}))
    from cosim.engine.master import Component, Master, System

    master = Master(System([Component("c", copy)], []))
    with master.session(0.0, 1.0) as _:
        f = master.fmus["c"]
        assert f.get_reals([f.vars["kh1"].valueReference]) == [2.75]


def test_an_integer_out_of_range_is_refused_by_the_plant(build_dir, tmp_path):
    copy = tmp_path / "HfvPlant.fmu"
    with zipfile.ZipFile(build_dir / "HfvPlant.fmu") as src, zipfile.ZipFile(copy, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr(f"resources/{START_VALUES_FILE}", "noise_seed i32 2147483648\n")
    values, logged = _instantiate(copy, ["V"])
    assert values is None and "i32 2147483648 is not a value of noise_seed" in logged


def test_an_input_the_system_sets_stays_out_of_the_bound_copy(build_dir, tmp_path):
    """A system may give an input that no connection drives a start value (one a connection drives is refused:
    tests/test_cli_bad_input.py); only parameters go into the file (an FMU refuses others)."""
    from cosim.engine.master import Component, Master, System

    sc, coupled = prepare("small-step", controller="lqr", build_dir=build_dir)
    plant = next(c for c in coupled.system.components if c.name == "plant")
    master = Master(System([Component("plant", plant.fmu, {"Phi": 0.27, "m": 9400.0})], []))
    ssp = export_ssp(master, tmp_path / "x.ssp", sc.name, 0.0, 1.0, sc.step)
    with zipfile.ZipFile(ssp) as z, zipfile.ZipFile(io.BytesIO(z.read("resources/HfvPlant.fmu"))) as fmu:
        bound = parse_start_values(fmu.read(f"resources/{START_VALUES_FILE}").decode())
        (tmp_path / "plant.fmu").write_bytes(z.read("resources/HfvPlant.fmu"))
    assert bound == {"m": 9400.0}
    assert _instantiate(tmp_path / "plant.fmu", ["m"])[0] == [9400.0]
