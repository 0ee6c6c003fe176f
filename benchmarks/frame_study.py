"""The frame study: the largest communication step at which the nominal scenario meets Table I's bounds.

For each controller and scheme, runs the nominal scenario at growing steps and
prints V~ and h~ ranges, whether Table I's bounds hold (-1 < V~ < 0.35 ft/s,
-2 < h~ < 3 ft) and how the run ended. Usage:

    python benchmarks/frame_study.py [--controllers sacd,sacd-improved,lqr] [--steps 0.001,0.002,...]
"""

from __future__ import annotations

import argparse

from cosim.reporting.metrics import run_metrics
from cosim.jobs.run import prepare

TABLE_I = {"V": (-1.0, 0.35), "h": (-2.0, 3.0)}


def meets_table_i(m: dict) -> bool:
    return (m["status"] == "ok" and TABLE_I["V"][0] < m["V_err_min"] and m["V_err_max"] < TABLE_I["V"][1]
            and TABLE_I["h"][0] < m["h_err_min"] and m["h_err_max"] < TABLE_I["h"][1])


def study_run(scenario: str, controller: str, step: float, scheme: str) -> dict:
    """Metrics of one run, every communication point recorded (a coarser record could alias a limit cycle)."""
    sc, master = prepare(scenario, controller=controller, step=step, scheme=scheme)
    result = master.run(sc.stop_time, sc.step, sc.scheme, sc.start_time, record_every=1)
    return run_metrics(result, sc.system.tracking, sc.system.commands)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="sacd,sacd-improved,lqr")
    ap.add_argument("--steps", default="0.001,0.002,0.003,0.004,0.005,0.006,0.008,0.01,0.02,0.03,0.05")
    ap.add_argument("--scenario", default="nominal")
    args = ap.parse_args()
    steps = [float(s) for s in args.steps.split(",")]
    print("| controller | scheme | step [s] | V~ min | V~ max | h~ min | h~ max | Table I | run |")
    print("|---|---|---|---|---|---|---|---|---|")
    for controller in args.controllers.split(","):
        for scheme in ("gauss-seidel", "jacobi"):
            largest = None
            for step in steps:
                m = study_run(args.scenario, controller, step, scheme)
                ok = meets_table_i(m)
                largest = step if ok and (largest is None or step > largest) else largest
                print(f"| {controller} | {scheme} | {step:g} | {m['V_err_min']:.4g} | {m['V_err_max']:.4g} | "
                      f"{m['h_err_min']:.4g} | {m['h_err_max']:.4g} | {'yes' if ok else 'no'} | "
                      f"{m['status']}{' at %.4g s' % m['end_time'] if m['status'] != 'ok' else ''} |", flush=True)
                if m["status"] != "ok":
                    break
            print(f"| {controller} | {scheme} | largest meeting Table I: {largest} | | | | | | |", flush=True)


if __name__ == "__main__":
    main()
