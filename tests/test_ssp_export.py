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
from fmpy.ssp.ssd import read_ssd
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.start_values import START_VALUES_FILE, format_start_values, parse_start_values
from cosim.config import catalog
from cosim.config.scenario import PROJECT_SCENARIOS, is_scenario
from cosim.engine.master import ConfigError, type_of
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
    """Inline in the ParameterBindings (OMSimulator, libcosim), a String's excepted, and, for this project's FMUs,
    in the copy itself: its modelDescription's start values and the start-values file its binary reads."""
    _, master, ssp = exported
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        for comp in master.system.components:
            element = root.find(f"ssd:System/ssd:Elements/ssd:Component[@name='{comp.name}']", NS)
            inline = {p.get("name"): p[0].get("value") for p in element.iterfind(".//ssv:Parameter", NS)}
            assert set(inline) == {k for k, v in comp.parameters.items() if not isinstance(v, str)}, comp.name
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


SCENARIOS = sorted(f.stem for f in PROJECT_SCENARIOS.glob("*.toml") if is_scenario(f))


@pytest.mark.parametrize("controller", list(catalog.CONTROLLERS))
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_no_binding_of_an_exported_scenario_system_is_a_string_and_each_has_its_variables_type(
        scenario, controller, build_dir, tmp_path):
    """OMSimulator 3.0 fails on a String binding (its capi hands ctypes a str): a String value goes only into the
    FMU copy's start values; every binding is Real, Integer or Boolean, the type the FMU declares."""
    sc, master = prepare(scenario, controller=controller, build_dir=build_dir)
    ssp = export_ssp(master, tmp_path / "x.ssp", sc.name, sc.start_time, sc.stop_time, sc.step)
    strings = 0
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
        assert root.find(".//ssv:String", NS) is None and root.find(".//ssc:String", NS) is None
        for comp in master.system.components:
            element = root.find(f"ssd:System/ssd:Elements/ssd:Component[@name='{comp.name}']", NS)
            declared = master.fmus[comp.name].vars
            for p in element.iterfind(".//ssv:Parameter", NS):
                kind = p[0].tag.removeprefix("{%s}" % NS["ssv"])
                assert kind in ("Real", "Integer", "Boolean") and kind == type_of(declared[p.get("name")]), \
                    (comp.name, p.get("name"), kind)
            text = {k: v for k, v in comp.parameters.items() if isinstance(v, str)}
            if text:
                with zipfile.ZipFile(io.BytesIO(z.read(element.get("source")))) as fmu:
                    bound = parse_start_values(fmu.read(f"resources/{START_VALUES_FILE}").decode())
                    starts = {v.get("name"): v[0].get("start")
                              for v in ET.fromstring(fmu.read("modelDescription.xml")).find("ModelVariables")}
                assert all(bound[k] == v and starts[k] == v for k, v in text.items()), comp.name
                strings += len(text)
    assert strings == (1 if controller.startswith("sacd") else 0)  # the SACD controller's variant
    assert sorted(c.name for c in read_ssd(str(ssp)).system.elements) == sorted(master.fmus)  # SSP 1.0 schema


def test_the_string_value_reaches_the_fmu_from_its_copy_alone(exported, tmp_path):
    """The SACD controller's copy in the package, instantiated by FMPy with nothing set, is the 'improved' one."""
    with zipfile.ZipFile(exported[2]) as z:
        (tmp_path / "c.fmu").write_bytes(z.read("resources/SacdController.fmu"))
    md = read_model_description(str(tmp_path / "c.fmu"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(tmp_path / "c.fmu"), tmp_path / "c"),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
    s.instantiate()
    try:
        vr = next(v.valueReference for v in md.modelVariables if v.name == "variant")
        assert s.getString([vr]) == [b"improved"]
    finally:
        s.freeInstance()


def test_a_string_value_for_an_fmu_not_ours_is_refused_in_one_line(build_dir, tmp_path):
    """Another tool's FMU (here the SACD controller as another generationTool would have written it) takes no start
    values from the export, and no binding may carry a String: the export says so rather than drop the value."""
    other = tmp_path / "OtherController.fmu"
    with zipfile.ZipFile(build_dir / "SacdController.fmu") as src, zipfile.ZipFile(other, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'generationTool="[^"]*"', b'generationTool="PythonFMU 0.7.0"', data)
            dst.writestr(item, data)
    sc, master = prepare("small-step", controller=str(other), build_dir=build_dir,
                         overrides={"controller": {"variant": "improved"}})
    with pytest.raises(ConfigError) as refused:
        export_ssp(master, tmp_path / "x.ssp", sc.name, sc.start_time, sc.stop_time, sc.step)
    message = str(refused.value)
    assert "\n" not in message and "'controller.variant' is a String" in message
    assert "OtherController.fmu is not an FMU of hfv-cosim" in message
    assert not (tmp_path / "x.ssp").exists()
    # Without the String it exports: the foreign copy is packed as it is, its values in the bindings.
    sc, master = prepare("small-step", controller=str(other), build_dir=build_dir,
                         overrides={"controller": {"kh1": 3.5}})
    ssp = export_ssp(master, tmp_path / "y.ssp", sc.name, sc.start_time, sc.stop_time, sc.step)
    with zipfile.ZipFile(ssp) as z:
        assert z.read("resources/OtherController.fmu") == other.read_bytes()
        assert "COMPONENT-parameters" in z.read(README).decode()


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
