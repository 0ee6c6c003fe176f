"""Cost of one flight-computer step: the laws alone, through the FMU, and in the master: SACD, NBC, LQR.

    python benchmarks/bench_controllers.py [--seconds 5]

Prints µs per step and what is left of a 1 kHz frame (1000 µs).
"""

from __future__ import annotations

import argparse
import time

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
    f = master.fmus["controller"]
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
    print(f"{'controller':<15} {'law alone':>10} {'FMU step':>10} {'master step':>12} {'frame left @1kHz':>17}")
    for name in ("sacd", "sacd-improved", "nbc", "lqr"):
        a, b, c = law_alone(name), through_fmu(name), in_master(name, args.seconds)
        print(f"{name:<15} {a:8.2f}us {b:8.2f}us {c:10.2f}us {100 * (1 - b / 1000):15.1f}%", flush=True)
    print("(FMU step: setReal of the 10 contract inputs, doStep, getReal of Phi and delta_e; master step: the "
          "whole nominal system, plant and reference included)")


if __name__ == "__main__":
    main()
