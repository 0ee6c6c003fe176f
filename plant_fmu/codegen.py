"""Generate the model's C variable tables and modelDescription.xml from `variables.py`."""

from __future__ import annotations

import hashlib
from xml.sax.saxutils import quoteattr

from . import __version__
from .variables import DESCRIPTION, MODEL_NAME, STATES, UNITS, VALUE_REFERENCE, Variable

# The C files of the FMU, in the order they are compiled; generic ones first.
GENERIC_SOURCES = ("fmi2_glue.c", "solver.c")
MODEL_SOURCES = ("model.c", "model_variables.c")
HEADERS = ("model.h", "solver.h", "model_variables.h")
LOG_CATEGORIES = {
    "logStatusWarning": "messages with status fmi2Warning",
    "logStatusDiscard": "messages with status fmi2Discard (the vehicle left its envelope)",
    "logStatusError": "messages with status fmi2Error (illegal calls and values)",
    "logCalls": "a line for every FMI call (debug logging)",
}


def _num(x: float) -> str:
    """Shortest round-tripping decimal form of a float."""
    return repr(float(x))


def _c_ident(name: str) -> str:
    return "vr_" + name.replace("(", "_").replace(")", "")


def model_description(variables: tuple[Variable, ...], guid: str = "{GUID}") -> str:
    """The text of modelDescription.xml for the given variable table."""
    index = {v.name: i + 1 for i, v in enumerate(variables)}
    sources = "".join(f'      <File name="{f}"/>\n' for f in GENERIC_SOURCES + MODEL_SOURCES)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_NAME}" guid="{guid}"',
        f'  description={quoteattr(DESCRIPTION)}',
        f'  generationTool="hfv-cosim {__version__}" variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        f'  <ModelExchange modelIdentifier="{MODEL_NAME}" canGetAndSetFMUstate="true"'
        ' canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="false">',
        f'    <SourceFiles>\n{sources}    </SourceFiles>',
        '  </ModelExchange>',
        f'  <CoSimulation modelIdentifier="{MODEL_NAME}" canHandleVariableCommunicationStepSize="true"'
        ' canGetAndSetFMUstate="true" canSerializeFMUstate="true"'
        ' canNotUseMemoryManagementFunctions="false">',
        f'    <SourceFiles>\n{sources}    </SourceFiles>',
        '  </CoSimulation>',
        '  <UnitDefinitions>',
    ]
    used = {v.unit for v in variables}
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
    lines.append('  <LogCategories>')
    for name, desc in LOG_CATEGORIES.items():
        lines.append(f'    <Category name="{name}" description={quoteattr(desc)}/>')
    lines.append('  </LogCategories>')
    lines.append('  <DefaultExperiment startTime="0" stopTime="5" stepSize="0.001"/>')
    lines.append('  <ModelVariables>')
    for i, v in enumerate(variables):
        attrs = (f'name={quoteattr(v.name)} valueReference="{VALUE_REFERENCE[v.name]}"'
                 f' causality="{v.causality}" variability="{v.variability}"')
        if v.initial:
            attrs += f' initial="{v.initial}"'
        attrs += f' description={quoteattr(v.description)}'
        real = []
        if v.derivative_of:
            real.append(f'derivative="{index[v.derivative_of]}"')
        if v.unit:
            real.append(f'unit="{v.unit}"')
        if v.display_unit:
            real.append(f'displayUnit="{v.display_unit}"')
        if v.nominal is not None:
            real.append(f'nominal="{_num(v.nominal)}"')
        if v.start is not None and v.initial != "calculated":
            real.append(f'start="{_num(v.start) if v.type == "Real" else int(v.start)}"')
        lines.append(f'    <!-- index {i + 1} -->')
        lines.append(f'    <ScalarVariable {attrs}>')
        lines.append(f'      <{v.type} {" ".join(real)}/>'.replace(f"<{v.type} />", f"<{v.type}/>"))
        lines.append('    </ScalarVariable>')
    lines.append('  </ModelVariables>')
    lines.append('  <ModelStructure>')

    def unknowns(tag: str, selected: list[Variable], with_deps: bool) -> None:
        lines.append(f'    <{tag}>')
        for v in selected:
            deps = ""
            if with_deps:
                deps = ' dependencies="' + " ".join(str(index[d]) for d in sorted(v.depends, key=index.get)) + '"'
            lines.append(f'      <Unknown index="{index[v.name]}"{deps}/>')
        lines.append(f'    </{tag}>')

    unknowns("Outputs", [v for v in variables if v.causality == "output"], True)
    unknowns("Derivatives", [v for v in variables if v.derivative_of], True)
    unknowns("InitialUnknowns", [v for v in variables if v.initial == "calculated"], False)
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


def guid_for(variables: tuple[Variable, ...]) -> str:
    """A GUID that is a hash of the interface, so that identical builds are identical."""
    h = hashlib.sha256(model_description(variables).encode()).hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}" + "}"


_CAUSALITY = {"parameter": "CAUSALITY_PARAMETER", "input": "CAUSALITY_INPUT",
              "output": "CAUSALITY_OUTPUT", "local": "CAUSALITY_LOCAL"}
_TYPE = {"Real": "TYPE_REAL", "Integer": "TYPE_INTEGER"}
_VARIABILITY = {"fixed": "VARIABILITY_FIXED", "tunable": "VARIABILITY_TUNABLE",
                "continuous": "VARIABILITY_CONTINUOUS"}


def c_header(variables: tuple[Variable, ...], guid: str) -> str:
    """model_variables.h: value references and sizes for the C code."""
    enum = ",\n".join(f"    {_c_ident(v.name)} = {VALUE_REFERENCE[v.name]}" for v in variables)
    return f"""/* Generated by plant_fmu/codegen.py from plant_fmu/variables.py. Do not edit. */
#ifndef MODEL_VARIABLES_H
#define MODEL_VARIABLES_H

#define MODEL_IDENTIFIER {MODEL_NAME}
#define MODEL_GUID "{guid}"
#define MODEL_N_REALS {len(variables)}
#define MODEL_N_STATES {len(STATES)}
#define MODEL_SOLVER_STEP_VR {VALUE_REFERENCE["solver_step"]}

typedef enum {{
{enum}
}} ModelValueReference;

#endif
"""


def c_table(variables: tuple[Variable, ...]) -> str:
    """model_variables.c: names, causality, variability, start and nominal of every variable."""
    rows = []
    for v in variables:
        start = _num(v.start) if v.start is not None else "0.0"
        nominal = _num(v.nominal) if v.nominal is not None else "1.0"
        rows.append(f'    {{"{v.name}", {_CAUSALITY[v.causality]}, {_VARIABILITY[v.variability]}, '
                    f'{_TYPE[v.type]}, {start}, {nominal}}}')
    body = ",\n".join(rows)
    return f"""/* Generated by plant_fmu/codegen.py from plant_fmu/variables.py. Do not edit. */
#include "model.h"

const VariableInfo model_variables[MODEL_N_REALS] = {{
{body}
}};
"""
