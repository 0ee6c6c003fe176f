"""Export a system as an SSP 1.0 package (SystemStructure.ssd plus the FMUs) that other masters load.

What each tool needs to reproduce the run without setting anything by hand:
- the stop time in the default experiment (OMSimulator reads it);
- the communication step twice: as OpenModelica's fixed-step master on the system
  (org.openmodelica, which OMSimulator reads) and as the OSP fixed-step algorithm in
  the default experiment (com.opensimulationplatform, which libcosim reads);
- the parameter values twice: inline in each component's ParameterBindings (which
  OMSimulator and libcosim apply), and bound into the copy of each of this project's
  FMUs inside the package, as its start values (resources/start_values.txt, which the
  FMU reads at instantiation, and the modelDescription's start attributes), so that a
  tool that applies a parameter set only when asked (ecos) or never (FMPy's
  simulate_ssp) runs them too. Another FMU's copy is left as it is: its values are in
  the bindings only, and documentation/README.txt says so;
- documentation/README.txt also says that an SSP has no way to ask for Gauss-Seidel, so
  every other tool runs the Jacobi scheme, and how to compare (`--scheme jacobi`).
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from fmpy.ssp.ssd import Parameter, ParameterSet

from controller.start_values import START_VALUES_FILE, format_start_values

from ..engine.master import Master, type_of
from ..reporting.results import atomic_file

NS = ('xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
      'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations" '
      'xmlns:oms="https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"')
OURS = "hfv-cosim"  # the generationTool of the FMUs that read a start-values file
README = "documentation/README.txt"


def _value(v) -> tuple[str, str]:
    if isinstance(v, bool):
        return "Boolean", "true" if v else "false"
    if isinstance(v, int):
        return "Integer", str(v)
    if isinstance(v, str):
        return "String", v
    return "Real", repr(float(v))


def system_structure(master: Master, name: str, start_time: float, stop_time: float, step: float,
                     resources: dict[str, str]) -> str:
    """The text of SystemStructure.ssd for a checked system."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssd:SystemStructureDescription {NS} name={quoteattr(name)} version="1.0">',
             f'  <ssd:System name={quoteattr(name)}>', '    <ssd:Elements>']
    for comp in master.system.components:
        f = master.fmus[comp.name]
        used = {}
        for sc, sv, dc, dv in master.connections:
            if sc == comp.name:
                used[sv] = "output"
            if dc == comp.name:
                used[dv] = "input"
        for pname in comp.parameters:  # a reader that maps bound values through connectors finds them
            if f.vars[pname].causality == "parameter":
                used.setdefault(pname, "parameter")
        lines.append(f'      <ssd:Component name={quoteattr(comp.name)} source={quoteattr(resources[comp.name])} '
                     'type="application/x-fmu-sharedlibrary">')
        if used:
            lines.append('        <ssd:Connectors>')
            for var, kind in used.items():
                lines.append(f'          <ssd:Connector name={quoteattr(var)} kind="{kind}">'
                             f'<ssc:{type_of(f.vars[var])}/></ssd:Connector>')  # SSP 1.0 names FMI 2.0 types
            lines.append('        </ssd:Connectors>')
        if comp.parameters:
            lines += ['        <ssd:ParameterBindings>', '          <ssd:ParameterBinding>',
                      '            <ssd:ParameterValues>',
                      f'              <ssv:ParameterSet version="1.0" name={quoteattr(comp.name + "-parameters")}>',
                      '                <ssv:Parameters>']
            for pname, pvalue in comp.parameters.items():
                kind, text = _value(pvalue)
                lines.append(f'                  <ssv:Parameter name={quoteattr(pname)}>'
                             f'<ssv:{kind} value={quoteattr(text)}/></ssv:Parameter>')
            lines += ['                </ssv:Parameters>', '              </ssv:ParameterSet>',
                      '            </ssd:ParameterValues>', '          </ssd:ParameterBinding>',
                      '        </ssd:ParameterBindings>']
        lines.append('      </ssd:Component>')
    lines += ['    </ssd:Elements>', '    <ssd:Connections>']
    for sc, sv, dc, dv in master.connections:
        lines.append(f'      <ssd:Connection startElement={quoteattr(sc)} startConnector={quoteattr(sv)} '
                     f'endElement={quoteattr(dc)} endConnector={quoteattr(dv)}/>')
    lines += ['    </ssd:Connections>',
              '    <ssd:Annotations>', '      <ssc:Annotation type="org.openmodelica">', '        <oms:Annotations>',
              '          <oms:SimulationInformation>',
              f'            <oms:FixedStepMaster description="oms-ma" stepSize="{step!r}" absoluteTolerance="1e-4" '
              'relativeTolerance="1e-4"/>',
              '          </oms:SimulationInformation>', '        </oms:Annotations>', '      </ssc:Annotation>',
              '    </ssd:Annotations>',
              '  </ssd:System>',
              f'  <ssd:DefaultExperiment startTime="{start_time!r}" stopTime="{stop_time!r}">',
              '    <ssd:Annotations>',
              '      <ssc:Annotation type="com.opensimulationplatform">',
              f'        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{step!r}"/></osp:Algorithm>',
              '      </ssc:Annotation>', '    </ssd:Annotations>', '  </ssd:DefaultExperiment>',
              '</ssd:SystemStructureDescription>', '']
    return "\n".join(lines)


def bound_copy(fmu: Path, values: dict[str, tuple[str, object]]) -> bytes:
    """The FMU with these start values: its modelDescription's start attributes rewritten, and the file its
    binary reads at instantiation added to resources/ (the GUID stays: the binary is the same)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = _with_starts(data, values)
            if item.filename != f"resources/{START_VALUES_FILE}":
                dst.writestr(item, data)
        dst.writestr(f"resources/{START_VALUES_FILE}", format_start_values(values))
    return buf.getvalue()


def _with_starts(description: bytes, values: dict[str, tuple[str, object]]) -> bytes:
    root = ET.fromstring(description)
    for v in root.find("ModelVariables"):
        if v.get("name") not in values:
            continue
        kind, value = values[v.get("name")]
        typed = v[0] if v.tag == "ScalarVariable" else v  # FMI 2 keeps the start in <Real>, FMI 3 on the variable
        typed.set("start", repr(float(value)) if kind == "Real" else
                  ("true" if value else "false") if kind == "Boolean" else str(value))
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _readme(master: Master, name: str, step: float, stop_time: float, bound: list[str], unbound: list[str]) -> str:
    lines = [f"{name}: a system exported by hfv-cosim export-ssp", "",
             f"Communication step {step!r} s, stop time {stop_time!r} s (the default experiment; the step also as",
             "OpenModelica's fixed-step master and as the OSP fixed-step algorithm).", "",
             "Scheme: an SSP cannot say Gauss-Seidel, so OMSimulator, libcosim and ecos run this system with the",
             "Jacobi scheme (every FMU's inputs taken at the start of the step). To compare with hfv-cosim, run",
             "the same scenario with:  hfv-cosim run --scheme jacobi", ""]
    if bound:
        lines += ["The parameter values are bound into the copies of " + ", ".join(bound) + " in resources/ (their",
                  "start values), so a tool applies them without selecting a parameter set; they are also inline",
                  "in each component's ParameterBindings."]
    if unbound:
        lines += ["The parameters of " + ", ".join(unbound) + " are in the ParameterBindings only: a tool that",
                  "applies a parameter set only when asked (ecos: init(parameter_set=...)) needs the set named",
                  "COMPONENT-parameters."]
    return "\n".join(lines) + "\n"


def export_ssp(master: Master, out: Path | str, name: str, start_time: float, stop_time: float,
               step: float) -> Path:
    """Write the .ssp archive: SystemStructure.ssd, resources/<fmu files> (this project's with the system's
    parameter values bound into them) and documentation/README.txt."""
    out = Path(out)
    resources: dict[str, str] = {}
    files: dict[str, bytes] = {}
    bound, unbound = [], []
    for comp in master.system.components:
        arc = f"resources/{Path(comp.fmu).name}"
        if arc in files:
            arc = f"resources/{comp.name}_{Path(comp.fmu).name}"
        f = master.fmus[comp.name]
        # Parameters only: a system may also give an input its start value (the bindings and the master's
        # initialization carry that), and an FMU refuses a start-values file that names no parameter.
        values = {k: (type_of(f.vars[k]), v) for k, v in comp.parameters.items()
                  if f.vars[k].causality == "parameter"}
        if values and (f.md.generationTool or "").startswith(OURS):
            files[arc] = bound_copy(Path(comp.fmu), values)
            bound.append(comp.name)
        else:
            files[arc] = Path(comp.fmu).read_bytes()
            if comp.parameters:
                unbound.append(comp.name)
        resources[comp.name] = arc
    ssd = system_structure(master, name, start_time, stop_time, step, resources)
    with atomic_file(out, "wb") as f:
        with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            for arc, data in files.items():
                z.writestr(arc, data)
            z.writestr(README, _readme(master, name, step, stop_time, bound, unbound))
    return out


def fmpy_parameter_set(master: Master):
    """The system's parameter values as one FMPy ParameterSet ('fmu.var' names), and those left out.

    FMPy's `simulate_ssp` ignores the parameter bindings of the .ssd and takes them this way;
    it cannot set String variables, so those are returned apart.
    """

    ps, left_out = ParameterSet(name="scenario"), []
    for comp in master.system.components:
        for name, value in comp.parameters.items():
            if isinstance(value, str):
                left_out.append(f"{comp.name}.{name}")
                continue
            p = Parameter(name=f"{comp.name}.{name}")
            p.type, p.value = _value(value)[0], value
            ps.parameters.append(p)
    return ps, left_out
