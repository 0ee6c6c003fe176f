"""Cost of one flight-computer step: the laws alone, through the FMU, and in the master: SACD, NBC, LQR.

    python benchmarks/bench_controllers.py [--seconds 5]

Prints µs per step, the FMU step as a multiple of its law, and what is left of a 1 kHz frame
(1000 µs). The first row is an FMU with the same variables and nothing behind them
(benchmarks/fmus/hfv_empty_slave.py): pythonfmu's own share of every FMU step.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.contract import CONTRACT_INPUTS, CONTRACT_OUTPUTS
from controller.lqr import LqrLaw
from controller.nbc import NbcLaw
from controller.nbc_params import NbcParameters
from controller.sacd import SacdLaw
from controller.sacd_params import SacdParameters
from cosim.jobs.run import prepare

SAMPLE = dict(V=7700.0, h=85000.0, gamma=0.0, theta=0.0287, Q=0.0, V_ref=7700.0, V_ref_dot=0.0,
              h_ref=85000.0, h_ref_dot=0.0, h_ref_ddot=0.0)  # held for 10^5 steps: no error to wind up


def best(fn, n: int, repeat: int = 5) -> float:
    """Best of `repeat` rounds of n calls, µs per call."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n)
    return 1e6 * min(times)


def law_alone(name: str) -> float:
    args = [SAMPLE[k] for k in CONTRACT_INPUTS]
    if name == "lqr":
        from controller.build import lqr_design
        from cosim.config.catalog import plant

        d = lqr_design(plant())
        law = LqrLaw(d["gains"], d["Phi_trim"], d["delta_e_trim"], d["theta_trim"])
        s = SAMPLE
        return best(lambda: law.step(1e-3, s["V"], s["h"], s["gamma"], s["theta"], s["Q"], s["V_ref"], s["h_ref"],
                                     s["h_ref_dot"]), 20000)
    if name == "nbc":
        law = NbcLaw(NbcParameters())
    else:
        law = SacdLaw(SacdParameters(variant="improved" if name == "sacd-improved" else "paper"))
    return best(lambda: law.step(1e-3, *args), 20000)


def through_fmu(name: str) -> float:
    """setReal of the contract inputs, doStep, getReal of the commands, raw ctypes, preallocated."""
    sc, master = prepare("nominal", controller=name)
    return _step_through(master, master.fmus["controller"])


def empty_fmu_step() -> float:
    """The same calls on EmptySlave.fmu, built here with pythonfmu (in a fresh interpreter, as ours are)."""
    from cosim.engine.master import Component, Master, System

    with tempfile.TemporaryDirectory(prefix="hfv-bench-empty-") as tmp:
        script = Path(__file__).parent / "fmus" / "hfv_empty_slave.py"
        subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "--dest", tmp],
                       check=True, capture_output=True)
        master = Master(System(components=[Component("controller", str(Path(tmp) / "EmptySlave.fmu"), {})],
                               connections=[], order=["controller"], record=[], optional_record=[],
                               source="the empty slave"))
        return _step_through(master, master.fmus["controller"])


def _step_through(master, f) -> float:
    with master.session(0.0, 1e9):
        in_vr = np.array([f.vars[n].valueReference for n in CONTRACT_INPUTS], dtype=np.uint32)
        in_val = np.array([SAMPLE[n] for n in CONTRACT_INPUTS])
        out_vr = np.array([f.vars[n].valueReference for n in CONTRACT_OUTPUTS], dtype=np.uint32)
        out_val = np.zeros(len(CONTRACT_OUTPUTS))
        h, iv, ix, ov, ox = f.handle, in_vr.ctypes.data, in_val.ctypes.data, out_vr.ctypes.data, out_val.ctypes.data
        n_in, n_out = len(in_vr), len(out_vr)
        state = {"t": 0.0}

        def one():
            f.set_real(h, iv, n_in, ix)
            f.do_step(h, state["t"], 1e-3, 1)
            f.get_real(h, ov, n_out, ox)
            state["t"] += 1e-3

        return best(one, 10000)


def in_master(name: str, seconds: float, repeat: int = 3) -> float:
    """Best of `repeat` runs of the nominal system, µs per macro step."""
    sc, master = prepare("nominal", controller=name)
    times = []
    for _ in range(repeat):
        r = master.run(seconds, sc.step, "gauss-seidel", record_every=10)
        times.append(1e6 * r.loop_time / r.steps)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    print(f"{'controller':<15} {'law alone':>10} {'FMU step':>10} {'x law':>6} {'master step':>12} "
          f"{'frame left @1kHz':>17}")
    empty = empty_fmu_step()
    print(f"{'(empty FMU)':<15} {'':>10} {empty:8.2f}us {'':>6} {'':>12} {100 * (1 - empty / 1000):15.1f}%",
          flush=True)
    for name in ("sacd", "sacd-improved", "nbc", "lqr"):
        a, b, c = law_alone(name), through_fmu(name), in_master(name, args.seconds)
        print(f"{name:<15} {a:8.2f}us {b:8.2f}us {b / a:6.2f} {c:10.2f}us {100 * (1 - b / 1000):15.1f}%",
              flush=True)
    print("(FMU step: setReal of the 10 contract inputs, doStep, getReal of Phi and delta_e; master step: the "
          "whole nominal system, plant and reference included; the empty FMU: pythonfmu's own share of an FMU "
          "step, the floor of x law)")


if __name__ == "__main__":
    main()
