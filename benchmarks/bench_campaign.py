"""Campaign throughput: runs per minute with 1 and 2 local Dask workers, side by side, and the efficiency.

    python benchmarks/bench_campaign.py [--runs 12] [--controller sacd] [--stop-time 200]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from cosim.jobs.campaign import run_campaign

DEFAULT_SPEC = Path(__file__).resolve().parent.parent / "scenarios" / "uncertainty-default.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--controller", default="sacd")
    ap.add_argument("--stop-time", type=float, default=None)
    ap.add_argument("--workers", default="1,2")
    args = ap.parse_args()
    rates = {}
    for k in (int(w) for w in args.workers.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_campaign("nominal", args.controller, args.runs, str(DEFAULT_SPEC), tmp, seed=99, workers=k,
                         stop_time=args.stop_time)
            rates[k] = 60.0 * args.runs / (time.perf_counter() - t0)  # cluster start-up included
    one = rates.get(1)
    print(f"{'workers':>8} {'runs/min':>9} {'speed-up':>9} {'efficiency':>11}")
    for k, r in rates.items():
        print(f"{k:>8} {r:9.2f} {r / one if one else float('nan'):9.2f} {r / one / k if one else float('nan'):10.0%}")


if __name__ == "__main__":
    main()
