"""An FMU that returns fmi2Warning: the master logs it and the run goes on to the end."""

from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path

import pytest

from cosim.engine.master import Component, Master, System
from plant_fmu.build import fmi_headers_dir

MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="WarningFmu" guid="{warning-fmu-test}" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="WarningFmu"/>
  <LogCategories><Category name="logStatusWarning"/></LogCategories>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/></Outputs><InitialUnknowns><Unknown index="2"/></InitialUnknowns></ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def warning_fmu(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("warning")
    so = d / "WarningFmu.so"
    subprocess.run(["gcc", "-std=c99", "-shared", "-fPIC", "-O1", "-Wall", "-Wextra", "-Werror",
                    f"-I{fmi_headers_dir()}", str(Path(__file__).parent / "c" / "warning_fmu.c"), "-o", str(so)],
                   check=True, capture_output=True)
    fmu = d / "WarningFmu.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", MD)
        z.write(so, "binaries/linux64/WarningFmu.so")
    return fmu


def test_warnings_are_logged_and_the_run_goes_on(warning_fmu, plant_fmu):
    system = System(components=[Component("w", warning_fmu), Component("plant", plant_fmu)],
                    connections=[("plant.Phi_applied", "w.u")], record=["w.y"], source="warning test")
    result = Master(system).run(1.0, 0.01, record_every=1)
    assert result.status == "ok" and result.end_time == pytest.approx(1.0) and result.steps == 100
    warnings = [line for line in result.log if "every step is a warning" in line]
    assert len(warnings) == 50 and warnings[0].startswith("w: [Warning]")
