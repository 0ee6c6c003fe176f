"""Native FMUs that fault on purpose (tests/c/fault_fmu.c), built in the test from a list of variables.

`controller_variables` gives the controller contract's; `copy_variables` copies another FMU's model
description (the plant's), so that the fault FMU takes its place in the system file.
"""

from __future__ import annotations

import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from fmpy import read_model_description

from plant_fmu.build import fmi_headers_dir

SOURCE = Path(__file__).resolve().parent.parent / "c" / "fault_fmu.c"
KINDS = {"segv": "FAULT_SEGV", "abort": "FAULT_ABORT", "exit0": "FAULT_EXIT0", "hang": "FAULT_HANG", "fpe": "FAULT_FPE"}
TYPES = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer", "Boolean": "Boolean",
         "String": "String"}


@dataclass
class Var:
    name: str
    vr: int
    type: str  # Real, Integer, Boolean, String
    causality: str
    variability: str
    value: float | int | bool | str  # what it holds from instantiation on
    initial: str | None = None  # as in the description copied (None: the standard's default)
    start: bool = True  # whether the description states the value as its start


def controller_variables(inputs: dict[str, float], outputs: dict[str, float]) -> list[Var]:
    """The contract's inputs and outputs as Reals, holding the given values (the trim point)."""
    out = [Var(n, i, "Real", "input", "continuous", v) for i, (n, v) in enumerate(inputs.items())]
    out += [Var(n, len(inputs) + i, "Real", "output", "continuous", v, "exact")
            for i, (n, v) in enumerate(outputs.items())]
    return out


def copy_variables(fmu: Path, values: dict[str, float]) -> list[Var]:
    """Another FMI 2.0 FMU's variables, with their start values, or `values` for those that have none."""
    md = read_model_description(str(fmu))
    out = []
    for v in md.modelVariables:
        kind = TYPES[v.type]
        default = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}[kind]
        if v.start is not None:
            value = {"Real": float, "Integer": int, "Boolean": lambda x: str(x).lower() in ("true", "1"),
                     "String": str}[kind](v.start)
        else:
            value = values.get(v.name, default)
        out.append(Var(v.name, v.valueReference, kind, v.causality, v.variability, value, v.initial,
                       v.start is not None))
    return out


def _header(variables: list[Var], kind: str, fault_time: float) -> str:
    lines = [f"#define FAULT_KIND {KINDS[kind]}", f"#define FAULT_TIME {fault_time!r}"]
    for c_type, fmi, macro, array, fmt in (("double", "Real", "N_REAL", "REAL_START", repr),
                                           ("int", "Integer", "N_INT", "INT_START", str),
                                           ("int", "Boolean", "N_BOOL", "BOOL_START", lambda x: str(int(x)))):
        mine = [v for v in variables if v.type == fmi]
        n = max((v.vr for v in mine), default=-1) + 1
        values = ["0"] * (n + 1)
        for v in mine:
            values[v.vr] = fmt(v.value)
        lines += [f"#define {macro} {n}", f"static const {c_type} {array}[{n + 1}] = {{{', '.join(values)}}};"]
    return "\n".join(lines) + "\n"


def _description(name: str, variables: list[Var]) -> str:
    rows = []
    for v in variables:
        attrs = f'name={quoteattr(v.name)} valueReference="{v.vr}" causality="{v.causality}" ' \
                f'variability="{v.variability}"' + (f' initial="{v.initial}"' if v.initial else "")
        value = str(v.value).lower() if v.type == "Boolean" else v.value
        start = f" start={quoteattr(str(value))}" if v.start else ""
        rows.append(f"    <ScalarVariable {attrs}><{v.type}{start}/></ScalarVariable>")
    outputs = "".join(f'<Unknown index="{i + 1}"/>' for i, v in enumerate(variables) if v.causality == "output")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{fault-{name}}}" generationTool="hfv-cosim tests">
  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure><Outputs>{outputs}</Outputs></ModelStructure>
</fmiModelDescription>
"""


def build_fault_fmu(dest: Path, name: str, variables: list[Var], kind: str = "segv",
                    fault_time: float = 0.2) -> Path:
    """dest/NAME.fmu: these variables, and fmi2DoStep faulting (segv, abort, exit0, hang, fpe) from fault_time on.
    Compiled with the plant's warning flags."""
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "fault_fmu_vars.h").write_text(_header(variables, kind, fault_time))
        so = Path(tmp) / f"{name}.so"
        subprocess.run(["gcc", "-std=c99", "-shared", "-fPIC", "-O1", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                        f"-I{fmi_headers_dir()}", f"-I{tmp}", str(SOURCE), "-o", str(so)],
                       check=True, capture_output=True, text=True)
        fmu = dest / f"{name}.fmu"
        with zipfile.ZipFile(fmu, "w") as z:
            z.writestr("modelDescription.xml", _description(name, variables))
            z.write(so, f"binaries/linux64/{name}.so")
    return fmu
