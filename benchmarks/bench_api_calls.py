"""What one API call costs where it is made, side by side: a plain script (forked), a script with a thread
(the warm server), a real Jupyter kernel (the warm server), and the command line for the floor of a new
interpreter. Each is the median of --calls calls of simulate(stop_time=--stop-time), after one warm-up call.

    python benchmarks/bench_api_calls.py [--calls 7] [--stop-time 2] [--controller lqr]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

TIMED = """
import json, statistics, sys, threading, time
import cosim
if {thread!r} == "thread":
    stop = threading.Event(); threading.Thread(target=stop.wait, daemon=True).start()
def one():
    t0 = time.perf_counter()
    sim = cosim.simulate("nominal", {controller!r}, stop_time={stop_time!r}, progress=False)
    assert sim.status == "ok", sim.reason
    return time.perf_counter() - t0
first = one()
times = [one() for _ in range({calls!r})]
print(json.dumps({{"first": first, "median": statistics.median(times), "threads": threading.active_count()}}))
"""


def in_script(thread: str, args) -> dict:
    code = TIMED.format(thread=thread, controller=args.controller, stop_time=args.stop_time, calls=args.calls)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def in_kernel(args) -> dict:
    """The same calls in a real ipykernel, run through jupyter_client as a notebook runs a cell."""
    from jupyter_client.manager import start_new_kernel  # optional: the test extra's

    km, kc = start_new_kernel(kernel_name="python3")
    try:
        code = TIMED.format(thread="", controller=args.controller, stop_time=args.stop_time, calls=args.calls)
        reply_text = []
        kc.execute(code)
        while True:
            msg = kc.get_iopub_msg(timeout=600)
            if msg["msg_type"] == "stream" and msg["content"]["name"] == "stdout":
                reply_text.append(msg["content"]["text"])
            if msg["msg_type"] == "error":
                raise RuntimeError("\n".join(msg["content"]["traceback"]))
            if msg["msg_type"] == "status" and msg["content"]["execution_state"] == "idle":
                break
        return json.loads("".join(reply_text).strip().splitlines()[-1])
    finally:
        kc.stop_channels()
        km.shutdown_kernel(now=True)


def command_line(args) -> dict:
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.calls):
            t0 = time.perf_counter()
            subprocess.run(["hfv-cosim", "run", "--controller", args.controller, "--stop-time", str(args.stop_time),
                            "--no-figures", "--out", tmp], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
    return {"first": times[0], "median": statistics.median(times[1:] or times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=7)
    ap.add_argument("--stop-time", type=float, default=2.0)
    ap.add_argument("--controller", default="lqr")
    args = ap.parse_args()
    os.environ.setdefault("HFV_COSIM_BUILD_DIR", os.path.abspath("build/fmus"))
    rows = {"script, one thread (fork)": in_script("", args),
            "script with a thread (server)": in_script("thread", args),
            "Jupyter kernel (server)": in_kernel(args),
            "hfv-cosim run (new interpreter)": command_line(args)}
    floor = rows["script, one thread (fork)"]["median"]
    print(f"simulate('nominal', {args.controller!r}, stop_time={args.stop_time:g}): median of {args.calls} calls")
    print(f"  {'where the call is made':<34} {'first call':>11} {'median':>9} {'vs fork':>8}")
    for name, r in rows.items():
        print(f"  {name:<34} {r['first']:>9.3f} s {r['median']:>7.3f} s {r['median'] / floor:>7.2f}x")


if __name__ == "__main__":
    main()
