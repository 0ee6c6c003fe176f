"""Generate a native model's C variable tables, modelDescription.xml (FMI 2.0 and 3.0) and build files
from its variable table (a `ModelSpec`: variables.py for the plant, reference_variables.py for the reference)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from xml.sax.saxutils import quoteattr

from . import __version__
from .tables import UNITS, ModelSpec, Variable

# The C files of the FMU, in the order they are compiled: the glue of its FMI version, then the
# version-independent instance and solver, then the model.
GLUE_SOURCES = {2: "fmi2_glue.c", 3: "fmi3_glue.c"}
GENERIC_SOURCES = ("instance.c", "solver.c")
MODEL_SOURCES = ("model.c", "model_variables.c")
HEADERS = ("instance.h", "model.h", "solver.h", "model_variables.h")


def source_files(fmi_version: int) -> tuple[str, ...]:
    """The C files an FMU of this FMI version is compiled from, in order."""
    return (GLUE_SOURCES[fmi_version], *GENERIC_SOURCES, *MODEL_SOURCES)

# Descriptions name the status of the standard the description is written for ({fmi}: fmi2 or fmi3)
# and what a Discard means for the model ({discard}).
LOG_CATEGORIES = {
    "logStatusWarning": "messages with status {fmi}Warning",
    "logStatusDiscard": "messages with status {fmi}Discard ({discard})",
    "logStatusError": "messages with status {fmi}Error (illegal calls and values)",
    "logCalls": "a line for every FMI call (debug logging)",
}
STEP_SIZE = "0.001"  # DefaultExperiment: start 0, the model's stop time, this step
# Outputs that depend on time itself, not only through states and inputs (ModelSpec.time_dependent_outputs):
# FMI 2 has no way to say so (time is no variable there); FMI 3 lists the independent variable among
# their dependencies. FMI 3 wants exactly one independent variable with a value reference of its own.
#
# FMI 3 value references are the variables' 1-based positions in ModelVariables: the table's variables
# in table order (value reference = table index + FMI3_VR_BASE), then time. The standard reads the
# `dependencies` of ModelStructure as value references; OMSimulator 3.x reads them as 1-based indices
# into ModelVariables, as FMI 2 has them (its ComponentFMU3CS.cpp). With value reference = position,
# both readings name the same variables (docs/plant.md, "Importing the plant").
FMI3_VR_BASE = 1


class _Independent(Variable):
    """The independent variable of FMI 3 (time): no `initial`, no start value."""

    @property
    def initial(self) -> str | None:
        return None


TIME = _Independent("time", "independent", "continuous", "s", "simulation time")


def _num(x: float) -> str:
    """Shortest round-tripping decimal form of a float."""
    return repr(float(x))


def _c_ident(name: str) -> str:
    return "vr_" + name.replace("(", "_").replace(")", "")


def _attrs(pairs: list[tuple[str, str]]) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in pairs)


def time_value_reference(model: ModelSpec) -> int:
    """The value reference of the independent variable in the model's FMI 3 description (the last position)."""
    return len(model.variables) + FMI3_VR_BASE


def fmi3_value_reference(model: ModelSpec) -> dict[str, int]:
    """Every variable's FMI 3 value reference, time's included: its 1-based position in ModelVariables."""
    return {**{name: vr + FMI3_VR_BASE for name, vr in model.value_reference.items()},
            TIME.name: time_value_reference(model)}


def _root(model: ModelSpec, identity: str, *extra: str) -> list[str]:
    """The XML declaration and the opening fmiModelDescription tag, common attributes included."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription {identity}',
             f'  description={quoteattr(model.description)}',
             f'  generationTool="hfv-cosim {__version__}" variableNamingConvention="structured"',
             *(f"  {e}" for e in extra)]
    lines[-1] += ">"
    return lines


def _unit_definitions(used: set[str | None]) -> list[str]:
    """UnitDefinitions with the units in `used` (the same element in FMI 2 and FMI 3)."""
    lines = ['  <UnitDefinitions>']
    for unit in UNITS:
        if unit.name not in used:
            continue
        base = " ".join(f'{k}="{e}"' for k, e in unit.base.items())
        factor = "" if unit.factor == 1.0 else f' factor="{_num(unit.factor)}"'
        lines.append(f'    <Unit name="{unit.name}">')
        lines.append(f'      <BaseUnit {base}{factor}/>')
        if unit.display:
            lines.append(f'      <DisplayUnit name="{unit.display[0]}" factor="{_num(unit.display[1])}"/>')
        lines.append('    </Unit>')
    lines.append('  </UnitDefinitions>')
    return lines


def _log_categories_and_default_experiment(model: ModelSpec, fmi: str) -> list[str]:
    lines = ['  <LogCategories>']
    for name, desc in LOG_CATEGORIES.items():
        text = desc.format(fmi=fmi, discard=model.discard)
        lines.append(f'    <Category name="{name}" description={quoteattr(text)}/>')
    lines.append('  </LogCategories>')
    experiment = [("startTime", "0"), ("stopTime", f"{model.stop_time:g}"), ("stepSize", STEP_SIZE)]
    lines.append(f'  <DefaultExperiment {_attrs(experiment)}/>')
    return lines


def _variable_attributes(v: Variable, vr: int) -> list[tuple[str, str]]:
    """The attributes every FMI version gives the variable (ScalarVariable in FMI 2)."""
    pairs = [("name", v.name), ("valueReference", str(vr)),
             ("causality", v.causality), ("variability", v.variability)]
    if v.initial:
        pairs.append(("initial", v.initial))
    return pairs + [("description", v.description)]


def _value_attributes(v: Variable, derivative: str | None) -> list[tuple[str, str]]:
    """The type-specific attributes (the <Real>/<Integer> element of FMI 2); `derivative` as the version
    refers to the state (index in FMI 2, value reference in FMI 3)."""
    pairs = []
    if derivative is not None:
        pairs.append(("derivative", derivative))
    if v.unit:
        pairs.append(("unit", v.unit))
    if v.display_unit:
        pairs.append(("displayUnit", v.display_unit))
    if v.nominal is not None:
        pairs.append(("nominal", _num(v.nominal)))
    if v.start is not None and v.initial != "calculated":
        pairs.append(("start", _num(v.start) if v.type == "Real" else str(int(v.start))))
    return pairs


def _model_structure(model: ModelSpec, with_time: bool
                     ) -> tuple[list[tuple[Variable, list[str]]], list[tuple[Variable, list[str]]], list[Variable]]:
    """The outputs and the state derivatives with the names they depend on (in value-reference order),
    and the initial unknowns.

    with_time: list the independent variable among the dependencies of the outputs that depend on
    time itself (FMI 3).
    """
    variables = model.variables
    names = {v.name for v in variables}
    assert set(model.time_dependent_outputs) <= names, "time_dependent_outputs names a variable the table lacks"
    vr = fmi3_value_reference(model).__getitem__  # the same order as the table's

    def deps(v: Variable) -> list[str]:
        extra = [TIME.name] if with_time and v.name in model.time_dependent_outputs else []
        return sorted([*v.depends, *extra], key=vr)

    outputs = [(v, deps(v)) for v in variables if v.causality == "output"]
    derivatives = [(v, deps(v)) for v in variables if v.derivative_of]
    # Outputs, calculated parameters, states and state derivatives with initial approx or calculated,
    # each once (FMI 2.0.x and FMI 3.0, ModelStructure/InitialUnknown(s)).
    states = {v.derivative_of for v in variables if v.derivative_of}
    initial = [v for v in variables
               if (v.causality in ("output", "calculatedParameter") or v.derivative_of or v.name in states)
               and v.initial in ("approx", "calculated")]
    return outputs, derivatives, initial


def model_description(model: ModelSpec, guid: str = "{GUID}") -> str:
    """The text of the FMI 2.0 modelDescription.xml of the model."""
    variables, name = model.variables, model.name
    index = {v.name: i + 1 for i, v in enumerate(variables)}
    sources = "".join(f'      <File name="{f}"/>\n' for f in source_files(2))
    lines = [
        *_root(model, f'fmiVersion="2.0" modelName="{name}" guid="{guid}"', 'numberOfEventIndicators="0"'),
        f'  <ModelExchange modelIdentifier="{name}" canGetAndSetFMUstate="true"'
        ' canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="false">',
        f'    <SourceFiles>\n{sources}    </SourceFiles>',
        '  </ModelExchange>',
        f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUstate="true" canSerializeFMUstate="true"'
        ' canNotUseMemoryManagementFunctions="false">',
        f'    <SourceFiles>\n{sources}    </SourceFiles>',
        '  </CoSimulation>',
        *_unit_definitions({v.unit for v in variables}),
        *_log_categories_and_default_experiment(model, "fmi2"),
        '  <ModelVariables>',
    ]
    for i, v in enumerate(variables):
        derivative = str(index[v.derivative_of]) if v.derivative_of else None
        lines.append(f'    <!-- index {i + 1} -->')
        lines.append(f'    <ScalarVariable {_attrs(_variable_attributes(v, i))}>')
        lines.append(f'      <{" ".join([v.type, _attrs(_value_attributes(v, derivative))]).rstrip()}/>')
        lines.append('    </ScalarVariable>')
    lines.append('  </ModelVariables>')
    outputs, derivatives, initial = _model_structure(model, with_time=False)
    lines.append('  <ModelStructure>')
    for tag, unknowns in (("Outputs", outputs), ("Derivatives", derivatives),
                          ("InitialUnknowns", [(v, None) for v in initial])):
        lines.append(f'    <{tag}>')
        for v, names in unknowns:
            deps = "" if names is None else f' dependencies="{" ".join(str(index[d]) for d in names)}"'
            lines.append(f'      <Unknown index="{index[v.name]}"{deps}/>')
        lines.append(f'    </{tag}>')
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


_FMI3_TYPE = {"Real": "Float64", "Integer": "Int32"}


def model_description_fmi3(model: ModelSpec, token: str) -> str:
    """The text of the FMI 3.0 modelDescription.xml for the given variable table.

    The same model as `model_description` (units, structure; value references are positions, see
    FMI3_VR_BASE), plus the independent variable `time` that FMI 3 requires, last. token: the
    instantiationToken (the FMI 2 GUID). The sources are described by sources/buildDescription.xml
    (`build_description`), not here.
    """
    variables, name, vr = model.variables, model.name, fmi3_value_reference(model).__getitem__
    lines = [
        *_root(model, f'fmiVersion="3.0" modelName="{name}" instantiationToken={quoteattr(token)}'),
        f'  <ModelExchange modelIdentifier="{name}" canGetAndSetFMUState="true"'
        ' canSerializeFMUState="true" needsCompletedIntegratorStep="true"/>',
        f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUState="true" canSerializeFMUState="true" hasEventMode="false"'
        ' canReturnEarlyAfterIntermediateUpdate="false" providesIntermediateUpdate="false"/>',
        *_unit_definitions({v.unit for v in (TIME, *variables)}),
        *_log_categories_and_default_experiment(model, "fmi3"),
        '  <ModelVariables>',
    ]
    for v in (*variables, TIME):
        derivative = str(vr(v.derivative_of)) if v.derivative_of else None
        attrs = _variable_attributes(v, vr(v.name)) + _value_attributes(v, derivative)
        lines.append(f'    <{_FMI3_TYPE[v.type]} {_attrs(attrs)}/>')
    lines.append('  </ModelVariables>')
    outputs, derivatives, initial = _model_structure(model, with_time=True)
    lines.append('  <ModelStructure>')
    for tag, unknowns in (("Output", outputs), ("ContinuousStateDerivative", derivatives)):
        for v, names in unknowns:
            lines.append(f'    <{tag} valueReference="{vr(v.name)}"'
                         f' dependencies="{" ".join(str(vr(d)) for d in names)}"/>')
    lines.extend(f'    <InitialUnknown valueReference="{vr(v.name)}"/>' for v in initial)
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


def build_description(model_identifier: str, sources: Sequence[str]) -> str:
    """The text of sources/buildDescription.xml (FMI 3.0): one build configuration compiling `sources`
    (C99, in this order). The headers sit beside them in sources/, which importers put on the include
    path, and the generated model_variables.h defines MODEL_IDENTIFIER: no IncludeDirectory or
    PreprocessorDefinition is needed."""
    files = "".join(f"      <SourceFile name={quoteattr(f)}/>\n" for f in sources)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier={quoteattr(model_identifier)}>\n'
            '    <SourceFileSet language="C99">\n'
            f'{files}'
            '    </SourceFileSet>\n'
            '  </BuildConfiguration>\n'
            '</fmiBuildDescription>\n')


def guid_for(model: ModelSpec) -> str:
    """A GUID that is a hash of the interface, both standards' descriptions (an FMI 3.0 description whose value
    references differ is another interface), so that identical builds are identical."""
    h = hashlib.sha256((model_description(model) + model_description_fmi3(model, "{GUID}")).encode()).hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}" + "}"


_CAUSALITY = {"parameter": "CAUSALITY_PARAMETER", "input": "CAUSALITY_INPUT",
              "output": "CAUSALITY_OUTPUT", "local": "CAUSALITY_LOCAL"}
_TYPE = {"Real": "TYPE_REAL", "Integer": "TYPE_INTEGER"}
_VARIABILITY = {"fixed": "VARIABILITY_FIXED", "tunable": "VARIABILITY_TUNABLE",
                "discrete": "VARIABILITY_DISCRETE", "continuous": "VARIABILITY_CONTINUOUS"}


def c_header(model: ModelSpec, guid: str) -> str:
    """model_variables.h: value references and sizes for the C code."""
    variables, refs = model.variables, model.value_reference
    enum = ",\n".join(f"    {_c_ident(v.name)} = {refs[v.name]}" for v in variables)
    defines = "".join(f"#define MODEL_{k} {v!r}\n" for k, v in model.c_defines.items())
    return f"""/* Generated by plant_fmu/codegen.py from the variable table of {model.name}. Do not edit. */
#ifndef MODEL_VARIABLES_H
#define MODEL_VARIABLES_H

#define MODEL_IDENTIFIER {model.name}
#define MODEL_GUID "{guid}"
#define MODEL_N_REALS {len(variables)}
#define FMI3_VR_BASE {FMI3_VR_BASE}u /* FMI 3 value reference = these + FMI3_VR_BASE: its position in ModelVariables */
#define MODEL_N_STATES {len(model.states)}
#define MODEL_SOLVER_STEP_VR {refs["solver_step"]}
#define MODEL_N_MEMORY {model.memory}
#define MODEL_DISCARD "{model.discard}"
{defines}

typedef enum {{
{enum}
}} ModelValueReference;

#endif
"""


def c_table(model: ModelSpec) -> str:
    """model_variables.c: names, causality, variability, start and nominal of every variable."""
    rows = []
    for v in model.variables:
        start = _num(v.start) if v.start is not None else "0.0"
        nominal = _num(v.nominal) if v.nominal is not None else "1.0"
        rows.append(f'    {{"{v.name}", {_CAUSALITY[v.causality]}, {_VARIABILITY[v.variability]}, '
                    f'{_TYPE[v.type]}, {start}, {nominal}}}')
    body = ",\n".join(rows)
    return f"""/* Generated by plant_fmu/codegen.py from the variable table of {model.name}. Do not edit. */
#include "model.h"

const VariableInfo model_variables[MODEL_N_REALS] = {{
{body}
}};
"""


def all_c(sources: Sequence[str]) -> str:
    """sources/all.c: every C file of the FMU in one translation unit, for importers that compile one file."""
    includes = "".join(f'#include "{f}"\n' for f in sources)
    return ("/* Generated by plant_fmu/codegen.py. The whole FMU in one translation unit: compile either this file\n"
            " * alone or the files it includes, never both. */\n" + includes)
