"""`hfv-cosim check-controller`: does an FMU obey the controller contract? Every violation, listed.

The contract is the one the system file states ([contract.controller] of
scenarios/hfv-system.toml by default): FMI 2.0 or 3.0, co-simulation, a binary for
this platform, and every contract input and output present as a Real with that
causality. Then a smoke run: a couple of simulated seconds of a scenario with the FMU
as its controller, supervised with a time limit. It must instantiate, initialize and
step, and its outputs must stay finite; a crash, a hang, a Discard, an Error or a
non-finite output is a violation, said with the FMU and call it happened in.
"""

from __future__ import annotations

import math
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from plant_fmu.fmi2_ctypes import fmu_problem

from ..config import catalog
from ..config.scenario import load_scenario, load_system
from ..engine.interrupt import INTERRUPT, Interrupt
from ..engine.master import FMI_VERSIONS, NATIVE_PLATFORMS, ConfigError, Contract, interface_problem, type_of
from ..engine.supervisor import Limits, sweep_stale
from .run import run_scenario

CHECK_TIMEOUT = 120.0  # s: the smoke run's time limit
SMOKE_SECONDS = 2.0  # simulated seconds of the smoke run


def violations(fmu: Path | str, contract: Contract) -> list[str]:
    """What keeps the FMU from serving as the controller; [] when it obeys the contract."""

    fmu = Path(fmu)
    problem = fmu_problem(fmu)
    if problem:
        return [f"{fmu.name}: {problem}"]
    try:
        md = read_model_description(str(fmu), validate=False)
    except Exception as exc:
        return [f"{fmu.name}: modelDescription.xml cannot be read: {str(exc).splitlines()[0] if str(exc) else exc}"]
    found = []
    version = FMI_VERSIONS.get(md.fmiVersion)
    problem = interface_problem(md)  # another FMI version, or no co-simulation interface
    if problem:
        found.append(f"it {problem}")
    else:
        member = f"binaries/{NATIVE_PLATFORMS[version]}/{md.coSimulation.modelIdentifier}.so"
        with zipfile.ZipFile(fmu) as z:
            if member not in z.namelist():
                found.append(f"no binary for this platform ({member})")
    variables = {v.name: v for v in md.modelVariables}
    for role, names in (("input", contract.inputs), ("output", contract.outputs)):
        for name in names:
            v = variables.get(name)
            if v is None:
                found.append(f"{role} '{name}' is missing")
                continue
            if v.causality != role:
                found.append(f"'{name}' has causality {v.causality}, the contract needs {role}")
            if type_of(v) != "Real":
                found.append(f"'{name}' has type {v.type}, the contract needs Real (Float64)")
    return [f"{fmu.name}: {f}" for f in found]


SMOKE_PREFIX = "hfv-cosim-smoke-"  # then the pid of the command


def smoke_violations(fmu: Path | str, contract: Contract, scenario: str = "nominal", seconds: float = 2.0,
                     limits: Limits = Limits(), build_dir: Path | str = catalog.DEFAULT_BUILD_DIR,
                     interrupt: Interrupt = INTERRUPT) -> tuple[list[str], str]:
    """Run `seconds` of the scenario with the FMU as its controller, supervised: (violations, what the run did)."""
    sc = load_scenario(scenario)
    stop = min(sc.stop_time, sc.start_time + seconds)
    what = f"smoke run ({stop - sc.start_time:g} s of {sc.name})"
    sweep_stale(SMOKE_PREFIX)  # the folders of smoke runs whose command was killed
    with tempfile.TemporaryDirectory(prefix=f"{SMOKE_PREFIX}{os.getpid()}-") as tmp:
        try:
            out = run_scenario(sc, tmp, controller=str(fmu), stop_time=stop, build_dir=build_dir, figures=False,
                               record_every=1, limits=limits, interrupt=interrupt)
        except ConfigError as exc:  # refused to instantiate or initialize, or its variables do not fit the system
            return [f"{what}: {str(exc).splitlines()[0]}"], what
    r = out.result
    found = []
    if r.status != "ok":
        found.append(f"{what}: {r.status}: {r.reason}")
    for name in contract.outputs:
        column = f"controller.{name}"
        if column in r.names:
            y = r.series(column)
            bad = np.flatnonzero(~np.isfinite(y))
            if len(bad):
                found.append(f"{what}: output {name} is {y[bad[0]]} at t = {r.time[bad[0]]:.6g} s")
    us = out.metrics.get("us_per_step")
    done = (f"{what}: {r.steps} steps, outputs finite" + (f", {us:.1f} µs per step" if us and math.isfinite(us)
                                                          else ""))
    return [f"{Path(fmu).name}: {v}" for v in found], done


@dataclass
class Checked:
    """check_controller's answer: every violation ([] when it obeys), the smoke run's note, the contract."""

    violations: list[str]
    note: str
    contract: Contract
    interrupted: bool = False  # Ctrl-C (or SIGTERM) during the smoke run: it gave no verdict


def check_controller(fmu: Path | str, system: Path | str, role: str = "controller", static: bool = False,
                     scenario: str = "nominal", limits: Limits = Limits(CHECK_TIMEOUT),
                     build_dir: Path | str = catalog.DEFAULT_BUILD_DIR, interrupt: Interrupt = INTERRUPT) -> Checked:
    """The static checks of the FMU against the system's contract for `role`, then (unless static, and only
    for the controller's role) the smoke run."""
    if not Path(fmu).is_file():
        raise ConfigError(f"{fmu}: no such file")
    contract = load_system(system).contracts.get(role)
    if contract is None:
        raise ConfigError(f"{system}: no [contract.{role}]")
    found, note = violations(fmu, contract), ""
    if not found and not static:
        if role != "controller":
            note = f"no smoke run: it runs an FMU as the controller, not as '{role}' (--static skips it)"
        else:
            found, note = smoke_violations(fmu, contract, scenario, SMOKE_SECONDS, limits, build_dir, interrupt)
    return Checked(found, note, contract, interrupted=interrupt.requested)
