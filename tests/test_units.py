"""units.json beside result.csv, and a run's `units`: the unit of every recorded column as the FMU's model
description declares it (its own unit attribute, else its declared type's, else ''), result.csv left as it was."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from fmpy.util import read_csv

from cosim.engine.master import Component, Master, System
from cosim.jobs.run import UNITS, run_scenario

from .fmus.fault_fmu import build_fault_fmu, controller_variables

TRIM_INPUTS = {"V": 7700.0, "h": 85000.0, "gamma": 0.0, "theta": 0.0287262, "Q": 0.0, "V_ref": 7700.0,
               "V_ref_dot": 0.0, "h_ref": 85000.0, "h_ref_dot": 0.0, "h_ref_ddot": 0.0}
TRIM_OUTPUTS = {"Phi": 0.268061, "delta_e": 0.21892}


def declared_units(fmu: Path | str) -> dict[str, str]:
    """Every variable's unit read straight from the archive's modelDescription.xml (not through FMPy): FMI 2.0's
    <Real unit> or its SimpleType's, FMI 3.0's <Float64 unit> or its Float64Type's; '' for none."""
    root = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    fmi2 = root.get("fmiVersion") == "2.0"
    types = {}
    for t in root.find("TypeDefinitions") if root.find("TypeDefinitions") is not None else ():
        typed = t.find("Real") if fmi2 else t
        if typed is not None:
            types[t.get("name")] = typed.get("unit") or ""
    units = {}
    for v in root.find("ModelVariables"):
        typed = v.find("Real") if fmi2 else v
        if typed is None or (not fmi2 and v.tag != "Float64"):
            continue
        units[v.get("name")] = typed.get("unit") or types.get(typed.get("declaredType"), "")
    return units


def header(csv: Path) -> list[str]:
    with open(csv) as f:
        return f.readline().rstrip("\n").split(",")


@pytest.mark.parametrize("plant", ["fmi2", "fmi3"])
def test_units_json_gives_every_result_csv_column_the_unit_its_model_description_declares(plant, build_dir, tmp_path):
    out = run_scenario("nominal", tmp_path, stop_time=0.05, build_dir=build_dir, figures=False, plant=plant)
    assert out.result.status == "ok"
    plant_md = ET.fromstring(zipfile.ZipFile(out.metrics["fmus"]["plant"]["file"]).read("modelDescription.xml"))
    assert plant_md.get("fmiVersion") == {"fmi2": "2.0", "fmi3": "3.0"}[plant]
    columns = header(tmp_path / "result.csv")
    units = json.loads((tmp_path / UNITS).read_text())
    assert list(units) == columns and units["time"] == "s"  # every column, in result.csv's order
    declared = {c: declared_units(f["file"]) for c, f in out.metrics["fmus"].items()}
    for column in columns[1:]:
        fmu, var = column.split(".", 1)
        assert units[column] == declared[fmu][var], column
    assert units["plant.V"] == "ft/s" and units["plant.alpha"] == "rad" and units["plant.eta1"] == ""
    assert out.result.units == {c: units[c] for c in columns[1:]} and list(out.result.units) == out.result.names
    assert tmp_path / UNITS in out.files
    # result.csv is as it was: FMPy's reader takes it, a column per recorded name.
    assert list(read_csv(str(tmp_path / "result.csv")).dtype.names) == columns


@pytest.mark.parametrize("version", [2, 3])
def test_a_variable_without_a_unit_of_its_own_has_its_declared_types(plant_fmus, tmp_path, version):
    """The plant with V's unit moved into a type definition (the binary as it is): the run gives V that unit."""
    copy = tmp_path / plant_fmus[version].name
    with zipfile.ZipFile(plant_fmus[version]) as src, zipfile.ZipFile(copy, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                root = ET.fromstring(data)
                v = next(v for v in root.find("ModelVariables") if v.get("name") == "V")
                typed = v.find("Real") if version == 2 else v
                assert typed.attrib.pop("unit") == "ft/s"
                typed.set("declaredType", "Velocity")
                types = ET.Element("TypeDefinitions")
                if version == 2:
                    ET.SubElement(ET.SubElement(types, "SimpleType", name="Velocity"), "Real", unit="ft/s")
                else:
                    ET.SubElement(types, "Float64Type", name="Velocity", unit="ft/s")
                root.insert(list(root).index(root.find("UnitDefinitions")) + 1, types)
                data = ET.tostring(root, encoding="utf-8", xml_declaration=True)
            dst.writestr(item, data)
    assert declared_units(copy)["V"] == "ft/s"  # through the type: V's own unit was taken away above
    master = Master(System([Component("plant", copy)], [], record=["plant.V", "plant.h", "plant.eta1"]))
    result = master.run(0.01, 0.001)
    assert result.status == "ok"
    assert result.units == {"plant.V": "ft/s", "plant.h": "ft", "plant.eta1": ""}


def test_a_crashed_runs_units_json_names_every_column_it_wrote(build_dir, tmp_path):
    """The simulation process dies in the controller's doStep at 0.2 s: units.json is there with result.csv's
    columns, and the result the parent makes of the rows has them too."""
    crashing = build_fault_fmu(tmp_path / "fmus", "CrashingController",
                               controller_variables(TRIM_INPUTS, TRIM_OUTPUTS), "segv")
    out = run_scenario("nominal", tmp_path / "run", controller=str(crashing), stop_time=1.0, build_dir=build_dir,
                       figures=False)
    assert out.result.status == "crashed"
    columns = header(tmp_path / "run" / "result.csv")
    units = json.loads((tmp_path / "run" / UNITS).read_text())
    assert list(units) == columns and units["plant.h"] == "ft" and units["controller.Phi"] == ""
    assert out.result.units == {c: units[c] for c in columns[1:]}
    assert tmp_path / "run" / UNITS in out.files
