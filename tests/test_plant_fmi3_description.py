"""The plant's FMI 3.0 modelDescription.xml and sources/buildDescription.xml.

Both are generated from the same variable table as the FMI 2.0 description; these tests read them
back with FMPy (no binary is needed) and compare them with the FMI 2.0 one.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.model_description import read_build_description
from fmpy.validation import validate_fmu

from plant_fmu import codegen
from plant_fmu.variables import MODEL_NAME, PLANT, STATES, VALUE_REFERENCE, VARIABLES

SOURCES = list(codegen.source_files(3))  # the FMI 3 FMU's C files in compile order
TOKEN = codegen.guid_for(PLANT)


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, Path]:
    """Both FMI 3 texts and the FMI 2 description as files, and a zip with the FMI 3 ones (no binaries)."""
    d = tmp_path_factory.mktemp("fmi3")
    md3 = d / "modelDescription.xml"
    md3.write_text(codegen.model_description_fmi3(PLANT, TOKEN))
    bd = d / "buildDescription.xml"
    bd.write_text(codegen.build_description(MODEL_NAME, SOURCES))
    md2 = d / "fmi2" / "modelDescription.xml"
    md2.parent.mkdir()
    md2.write_text(codegen.model_description(PLANT, TOKEN))
    fmu = d / f"{MODEL_NAME}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.write(md3, "modelDescription.xml")
        z.write(bd, "sources/buildDescription.xml")
    return {"md3": md3, "bd": bd, "md2": md2, "fmu": fmu}


@pytest.fixture(scope="module")
def md3(written):
    return read_model_description(str(written["fmu"]), validate=True, validate_variable_names=True,
                                  validate_model_structure=True)


@pytest.fixture(scope="module")
def md2(written):
    return read_model_description(str(written["md2"]), validate=True, validate_model_structure=True)


def test_fmpy_accepts_the_fmi3_description_against_schema_and_its_rules(written, md3):
    """Schema, naming convention, model structure, start values, units: FMPy finds no problem."""
    assert validate_fmu(str(written["fmu"])) == []
    assert md3.fmiVersion == "3.0"
    assert md3.guid == TOKEN  # instantiationToken: the FMI 2 GUID
    assert md3.modelExchange.modelIdentifier == md3.coSimulation.modelIdentifier == MODEL_NAME
    assert md3.coSimulation.canHandleVariableCommunicationStepSize
    assert md3.modelExchange.canGetAndSetFMUstate and md3.coSimulation.canSerializeFMUstate
    assert md3.modelExchange.needsCompletedIntegratorStep
    assert (md3.numberOfContinuousStates, md3.numberOfEventIndicators) == (len(STATES), 0)


def test_fmi3_declares_time_as_the_one_independent_variable_with_a_value_reference_of_its_own(md3):
    """FMI 3 requires exactly one independent variable; it comes last, after the table's variables."""
    (time,) = [v for v in md3.modelVariables if v.causality == "independent"]
    assert (time.name, time.type, time.variability, time.unit) == ("time", "Float64", "continuous", "s")
    assert time.start is None and time.initial is None
    assert time.valueReference == codegen.time_value_reference(PLANT) == len(md3.modelVariables)
    assert time.valueReference not in {v.valueReference for v in md3.modelVariables if v is not time}


def test_every_fmi3_value_reference_is_its_1_based_position_in_model_variables(md3):
    """So that a reader that takes `dependencies` as positions (OMSimulator 3.x) finds what the standard's
    value references name."""
    assert [v.valueReference for v in md3.modelVariables] == list(range(1, len(md3.modelVariables) + 1))


def _dependencies(text: str) -> list[tuple[str, str, list[int]]]:
    """(tag, unknown's value reference, its `dependencies` numbers) of every ModelStructure entry of an FMI 3
    description."""
    import xml.etree.ElementTree as ET

    structure = ET.fromstring(text).find("ModelStructure")
    return [(e.tag, e.get("valueReference"), [int(x) for x in e.get("dependencies", "").split()])
            for e in structure]


@pytest.mark.parametrize("model", ["plant", "reference"])
def test_both_readings_of_fmi3_dependencies_resolve_every_entry_to_the_same_variables(model):
    """The standard's (value references) and OMSimulator's (1-based positions in ModelVariables) readings of
    every `dependencies` entry name the same existing variables, and the standard's reading still gives
    the FMI 2 description's dependencies (plus time where it belongs)."""
    import xml.etree.ElementTree as ET

    from plant_fmu.reference_variables import REFERENCE

    spec = PLANT if model == "plant" else REFERENCE
    text = codegen.model_description_fmi3(spec, codegen.guid_for(spec))
    variables = list(ET.fromstring(text).find("ModelVariables"))
    by_vr = {int(v.get("valueReference")): v.get("name") for v in variables}
    by_position = {i + 1: v.get("name") for i, v in enumerate(variables)}
    entries = _dependencies(text)
    assert entries and any(deps for _, _, deps in entries)
    for _, unknown, deps in entries:
        assert by_vr[int(unknown)] == by_position[int(unknown)]
        for d in deps:
            assert d in by_vr and d in by_position and by_vr[d] == by_position[d], (unknown, d)
    fmi2 = {v.name: v for v in spec.variables}
    for tag, unknown, deps in entries:
        if tag in ("Output", "ContinuousStateDerivative"):
            name = by_vr[int(unknown)]
            expected = set(fmi2[name].depends) | ({"time"} if name in spec.time_dependent_outputs else set())
            assert {by_vr[d] for d in deps} == expected, name


def test_every_fmi2_variable_is_in_fmi3_with_the_same_causality_variability_unit_and_start(md2, md3):
    """Every FMI 2 variable, and only `time` besides: Real as Float64, Integer as Int32, the value reference
    one more (a position, not an index), all else equal."""
    declared = {v.name: v for v in md3.modelVariables}
    assert set(declared) == {v.name for v in md2.modelVariables} | {"time"}
    fmi3_type = {"Real": "Float64", "Integer": "Int32"}
    for v2 in md2.modelVariables:
        v3 = declared[v2.name]
        assert (v3.valueReference, v3.causality, v3.variability, v3.initial) == (
            v2.valueReference + codegen.FMI3_VR_BASE, v2.causality, v2.variability, v2.initial), v2.name
        assert (v3.type, v3.unit, v3.displayUnit, v3.nominal) == (
            fmi3_type[v2.type], v2.unit, v2.displayUnit, v2.nominal), v2.name
        assert v3.start == v2.start and v3.description == v2.description, v2.name


def test_fmi3_derivative_attributes_refer_to_the_state_by_value_reference(md2, md3):
    """FMI 2 gives the state's index in ModelVariables, FMI 3 its value reference; both reach it."""
    by_name2 = {v.name: v for v in md2.modelVariables}
    for v3 in md3.modelVariables:
        if v3.derivative is not None:
            assert v3.derivative.name == by_name2[v3.name].derivative.name == v3.name[4:-1]
    raw = {line.split('name="')[1].split('"')[0]: line for line in codegen.model_description_fmi3(
        PLANT, TOKEN).splitlines() if line.lstrip().startswith("<Float64")}
    assert f'derivative="{VALUE_REFERENCE["V"] + codegen.FMI3_VR_BASE}"' in raw["der(V)"]


def _structure(unknowns) -> list[tuple[str, frozenset[str] | None]]:
    return [(u.variable.name, None if u.dependencies is None else frozenset(d.name for d in u.dependencies))
            for u in unknowns]


def test_fmi3_lists_the_same_outputs_state_derivatives_and_dependencies_as_fmi2(md2, md3):
    """The same lists in the same order; FMI 3 adds only `time`, to the outputs that draw sensor noise."""
    for fmi2, fmi3 in ((md2.outputs, md3.outputs), (md2.derivatives, md3.derivatives)):
        s2, s3 = _structure(fmi2), _structure(fmi3)
        assert [n for n, _ in s3] == [n for n, _ in s2]
        for (name, deps2), (_, deps3) in zip(s2, s3):
            assert deps3 - {"time"} == deps2, name
            assert ("time" in deps3) == (name in PLANT.time_dependent_outputs), name
    assert set(PLANT.time_dependent_outputs) <= {u.variable.name for u in md3.outputs}


def test_fmi3_initial_unknowns_are_the_outputs_states_and_derivatives_calculated_at_initialization(md2, md3):
    """Every output, state and state derivative with initial="calculated", once, as in FMI 2."""
    names = [u.variable.name for u in md3.initialUnknowns]
    assert names == [u.variable.name for u in md2.initialUnknowns]
    assert len(names) == len(set(names))
    states = {v.derivative_of for v in VARIABLES if v.derivative_of}
    assert set(names) == {v.name for v in VARIABLES if v.causality == "output" or v.derivative_of
                          or v.name in states}


def test_fmpy_reads_the_source_files_in_compile_order_from_the_build_description(written, md3):
    """Both read directly and through the FMU, the one configuration lists the C files in order."""
    for configurations in (read_build_description(str(written["bd"])), md3.buildConfigurations):
        (config,) = configurations
        assert config.modelIdentifier == MODEL_NAME
        (file_set,) = config.sourceFileSets
        assert file_set.sourceFiles == SOURCES
        assert file_set.language == "C99"
        assert file_set.preprocessorDefinitions == [] and file_set.includeDirectories == []


def test_build_description_takes_the_source_list_it_is_given(tmp_path):
    """The caller chooses the sources (e.g. an FMI 3 glue in place of the FMI 2 one)."""
    path = tmp_path / "buildDescription.xml"
    path.write_text(codegen.build_description("Other", ["fmi3_glue.c", "solver.c", "a & b.c"]))
    (config,) = read_build_description(str(path))
    assert config.modelIdentifier == "Other"
    assert config.sourceFileSets[0].sourceFiles == ["fmi3_glue.c", "solver.c", "a & b.c"]


def test_fmi2_and_fmi3_share_units_log_categories_and_default_experiment(md2, md3):
    """The same units (display units included), log categories and default experiment."""
    def units(md):
        return [(u.name, u.baseUnit.factor, [(d.name, d.factor) for d in u.displayUnits])
                for u in md.unitDefinitions]
    assert units(md3) == units(md2)
    assert [c.name for c in md3.logCategories] == [c.name for c in md2.logCategories]
    assert [c.description for c in md3.logCategories] == [
        c.description.replace("fmi2", "fmi3") for c in md2.logCategories]
    assert md3.defaultExperiment.startTime == md2.defaultExperiment.startTime == "0"
    assert md3.defaultExperiment.stopTime == md2.defaultExperiment.stopTime == "5"
    assert md3.defaultExperiment.stepSize == md2.defaultExperiment.stepSize == "0.001"
