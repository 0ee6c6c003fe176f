"""Pacing to the wall clock: three ways of waiting for a 1 ms deadline, side by side, then paced runs of a system.

    python benchmarks/bench_realtime.py [--frames 5000] [--seconds 10] [--controller sacd]

(1) An empty frame loop, 1 ms period, waiting with
    - `time.sleep` until the deadline,
    - `time.sleep` until 150 µs before it, then spinning,
    - this project's pacer (cosim/engine/pacing.py: a learned margin, 2 ms at first, then spinning);
    each prints the lateness of the frame starts (p50, p99, max) and the frames late by more than 50 µs.
(2) `hfv-cosim run --realtime` of the nominal scenario (supervised, result.csv written as it goes),
    factor 1 and factor 2: lateness, overruns and those over budget, the wall time against the target.
Run it on a quiet machine: what else runs preempts the loop and shows as lateness.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.engine.interrupt import Interrupt
from cosim.engine.pacing import Pacer

PERIOD_NS = 1_000_000


class _Nothing:
    """No rows and no step times to hand on: the pacer's wait alone."""

    waiting = None

    def pending(self) -> int:
        """No recorded rows wait."""
        return 0

    def unwritten(self) -> int:
        """No step times wait."""
        return 0

    def warm(self) -> None:
        """Nothing to warm."""


def empty_loop(frames: int, wait) -> np.ndarray:
    """Lateness [µs] of each frame start of an empty loop that waits with wait(deadline_ns) -> start_ns."""
    clock = time.perf_counter_ns
    late = np.zeros(frames)
    base = clock() + PERIOD_NS
    for k in range(frames):
        deadline = base + k * PERIOD_NS
        late[k] = (wait(deadline) - deadline) / 1e3
    return late


def sleep_only(deadline: int) -> int:
    """Sleep until the deadline; the clock on waking."""
    now = time.perf_counter_ns()
    if deadline > now:
        time.sleep((deadline - now) / 1e9)
    return time.perf_counter_ns()


def sleep_then_spin(deadline: int, margin: int = 150_000) -> int:
    """Sleep until `margin` ns before the deadline, then spin to it; the clock at the end."""
    clock = time.perf_counter_ns
    now = clock()
    if deadline - now > margin:
        time.sleep((deadline - now - margin) / 1e9)
    while (now := clock()) < deadline:
        pass
    return now


def line(name: str, late: np.ndarray) -> str:
    """One row of part (1)."""
    return (f"  {name:<40} {np.percentile(late, 50):9.2f} {np.percentile(late, 99):9.2f} {late.max():9.0f} "
            f"{int((late > 50).sum()):>8}")


def paced_run(controller: str, seconds: float, factor: float) -> dict:
    """The metrics.json of `hfv-cosim run --realtime FACTOR` of the nominal scenario."""
    with tempfile.TemporaryDirectory(prefix="hfv-rt-") as tmp:
        subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--controller", controller, "--stop-time",
                        str(seconds), "--realtime", str(factor), "--no-figures", "--out", tmp], check=True,
                       capture_output=True)
        return json.loads((Path(tmp) / "metrics.json").read_text())


def main() -> int:
    """Print parts (1) and (2) side by side."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000, help="frames of the empty loops (default 5000)")
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of the paced runs")
    parser.add_argument("--controller", default="sacd")
    args = parser.parse_args()
    print(f"(1) empty 1 ms frames, {args.frames} each: lateness of the frame start [µs]")
    print(f"  {'wait':<40} {'p50':>9} {'p99':>9} {'max':>9} {'> 50 µs':>8}")
    pacer = Pacer(_Nothing(), _Nothing(), Interrupt())
    for name, wait in (("time.sleep to the deadline", sleep_only),
                       ("sleep to 150 µs before, then spin", sleep_then_spin),
                       ("hfv-cosim pacer (learned margin, spin)", pacer.pace)):
        print(line(name, empty_loop(args.frames, wait)), flush=True)
    print(f"  the pacer's margin at the end: {pacer.margin_ns / 1e3:.0f} µs after {pacer.sleeps} sleeps "
          f"(latest wake-up {pacer.worst_wake_ns / 1e3:.0f} µs)")
    print(f"(2) hfv-cosim run --realtime, nominal with {args.controller}, {args.seconds:g} s at 1 kHz")
    print(f"  {'factor':>6} {'p50 µs':>9} {'p99 µs':>9} {'max µs':>9} {'overruns':>9} {'over budget':>11} "
          f"{'by the wait':>11} {'wall s':>8} {'target s':>8} {'error':>8}  controller doStep p50/p99/max µs")
    for factor in (1.0, 2.0):
        m = paced_run(args.controller, args.seconds, factor)
        rt, s = m["realtime"], m["step_timing"]["controller"]["doStep"]
        late = rt["lateness"]
        print(f"  {factor:6g} {late['p50_us']:9.2f} {late['p99_us']:9.2f} {late['max_us']:9.0f} {rt['overruns']:9d} "
              f"{rt['overruns_over_budget']:11d} {rt['late_by_the_wait']:11d} {rt['wall_s']:8.3f} "
              f"{rt['target_wall_s']:8.3f} {100 * rt['wall_error']:+7.3f}%  "
              f"{s['p50_us']:.3g}/{s['p99_us']:.3g}/{s['max_us']:.4g}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
