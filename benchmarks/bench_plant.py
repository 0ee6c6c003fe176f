"""Benchmark of the plant FMU: derivative evaluation, one 1 ms fmi2DoStep, an empty FMI call.

Side by side in one run: in C in the same process (the floor), through raw
ctypes calls on preallocated arrays, and through FMPy's FMU2Slave/FMU2Model.
Usage: python benchmarks/bench_plant.py [--fmu PATH]
"""

from __future__ import annotations

import argparse
import ctypes
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model, FMU2Slave

from plant_fmu.fmi2_ctypes import CoSimulation, LogCapture, ModelExchange, RawFmu2, binary_path
from plant_fmu.build import CFLAGS, ensure_built, shipped_sources


def per_call(fn, n: int) -> float:
    """Best of 5 rounds of n calls, in seconds per call."""
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def c_figures(fmu: Path) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        sources = shipped_sources(fmu, Path(tmp) / "sources")
        exe = Path(tmp) / "plant_bench"
        flags = [f for f in CFLAGS if f not in ("-fPIC", "-fvisibility=hidden")]
        subprocess.run(["gcc", *flags, "-I", str(sources[0].parent), "-o", str(exe),
                        str(Path(__file__).with_name("plant_bench.c")), *map(str, sources), "-lm"], check=True)
        best: dict[str, float] = {}
        for _ in range(3):
            out = subprocess.run([str(exe), "400000"], capture_output=True, text=True, check=True).stdout
            for line in out.split("\n"):
                if line:
                    name, ns = line.split()
                    best[name] = min(best.get(name, float("inf")), float(ns))
        return best


def python_figures(fmu: Path, n: int) -> dict[str, dict[str, float]]:
    md = read_model_description(str(fmu))
    unzip = extract(str(fmu))
    ident = md.coSimulation.modelIdentifier
    log = LogCapture()
    raw = RawFmu2(binary_path(unzip, ident))
    vr0 = RawFmu2.vrs([0])
    buf = (ctypes.c_double * 9)()
    figs: dict[str, dict[str, float]] = {"ctypes": {}, "FMPy": {}}

    cs = raw.fmi2Instantiate(b"cs", CoSimulation, md.guid.encode(), b"", ctypes.byref(log.callbacks), 0, 0)
    raw.fmi2SetupExperiment(cs, 0, 0.0, 0.0, 0, 0.0)
    raw.fmi2EnterInitializationMode(cs)
    raw.fmi2ExitInitializationMode(cs)
    figs["ctypes"]["empty_call"] = per_call(lambda: raw.fmi2GetReal(cs, vr0, 0, buf), n)
    start = ctypes.c_void_p()
    raw.fmi2GetFMUstate(cs, ctypes.byref(start))
    t = [0.0, 0]

    def raw_step():
        # The open-loop plant diverges in about 10 s: go back to the start every second.
        if t[1] % 1000 == 0:
            raw.fmi2SetFMUstate(cs, start)
            t[0] = 0.0
        if raw.fmi2DoStep(cs, t[0], 1e-3, 1) != 0:
            raise RuntimeError(log.last())
        t[0] += 1e-3
        t[1] += 1

    figs["ctypes"]["do_step"] = per_call(raw_step, n)
    raw.fmi2FreeInstance(cs)

    me = raw.fmi2Instantiate(b"me", ModelExchange, md.guid.encode(), b"", ctypes.byref(log.callbacks), 0, 0)
    raw.fmi2SetupExperiment(me, 0, 0.0, 0.0, 0, 0.0)
    raw.fmi2EnterInitializationMode(me)
    raw.fmi2ExitInitializationMode(me)
    from fmpy.fmi2 import fmi2EventInfo

    raw.fmi2NewDiscreteStates(me, ctypes.byref(fmi2EventInfo()))
    raw.fmi2EnterContinuousTimeMode(me)
    x = (ctypes.c_double * 9)()
    raw.fmi2GetContinuousStates(me, x, 9)

    def raw_derivatives():
        raw.fmi2SetContinuousStates(me, x, 9)
        raw.fmi2GetDerivatives(me, buf, 9)

    figs["ctypes"]["derivatives"] = per_call(raw_derivatives, n)
    raw.fmi2FreeInstance(me)

    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=ident, instanceName="fmpy")
    slave.instantiate(callbacks=log.callbacks)
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    figs["FMPy"]["empty_call"] = per_call(lambda: slave.getReal([]), n)
    state = slave.getFMUstate()
    t = [0.0, 0]

    def fmpy_step():
        if t[1] % 1000 == 0:
            slave.setFMUstate(state)
            t[0] = 0.0
        slave.doStep(t[0], 1e-3)
        t[0] += 1e-3
        t[1] += 1

    figs["FMPy"]["do_step"] = per_call(fmpy_step, n)
    slave.freeInstance()

    model = FMU2Model(guid=md.guid, unzipDirectory=unzip, modelIdentifier=ident, instanceName="fmpy-me")
    model.instantiate(callbacks=log.callbacks)
    model.setupExperiment(startTime=0.0)
    model.enterInitializationMode()
    model.exitInitializationMode()
    model.newDiscreteStates()
    model.enterContinuousTimeMode()

    def fmpy_derivatives():
        model.setContinuousStates(x, 9)
        model.getDerivatives(buf, 9)

    figs["FMPy"]["derivatives"] = per_call(fmpy_derivatives, n)
    model.freeInstance()
    return {k: {name: s * 1e9 for name, s in v.items()} for k, v in figs.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmu", type=Path, help="plant FMU (default: build it)")
    parser.add_argument("-n", type=int, default=20000, help="calls per round from Python")
    args = parser.parse_args(argv)
    fmu = args.fmu or ensure_built()
    c = c_figures(fmu)
    py = python_figures(fmu, args.n)
    rows = [("empty FMI call (fmi2GetReal, 0 values)", "empty_call"),
            ("one derivative evaluation (ME: set states + get derivatives)", "derivatives"),
            ("one fmi2DoStep, 1 ms, default 1 ms RK4 step", "do_step")]
    print(f"{'':<62} {'C, in process':>14} {'raw ctypes':>12} {'FMPy':>12}")
    for label, key in rows:
        print(f"{label:<62} {c[key]:>11.0f} ns {py['ctypes'][key] / 1e3:>9.2f} µs {py['FMPy'][key] / 1e3:>9.2f} µs")
    print("(C derivative figure: the model function alone; the Python columns include the FMI calls)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
