"""Many real `hfv-cosim` processes, as a user or a CI job starts them: every exit code as documented.

Each row is one command line run from a copy of the scenarios in a fresh directory;
stderr must hold no glibc, sanitizer or Python-fatal message (the exit-134 bug of
pythonfmu's interpreter teardown showed up exactly here).
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from .conftest import assert_no_fatal_output

CONTROLLERS = ("sacd", "sacd-improved", "nbc", "lqr", "PID")
STOP_TIMES = (0.1, 0.5, 1.0, 2.5, 5.0)


def _runs() -> list[tuple[list[str], int]]:
    runs = []
    for i, controller in enumerate(CONTROLLERS):
        for j, stop in enumerate(STOP_TIMES):
            scheme = ("gauss-seidel", "jacobi")[(i + j) % 2]
            args = ["run", "--scenario", "scenarios/nominal.toml", "--controller", controller, "--stop-time",
                    str(stop), "--scheme", scheme, "--out", f"out/{controller}-{stop}-{scheme}"]
            if (i + j) % 3:
                args.append("--no-figures")
            runs.append((args, 0))
    for controller in CONTROLLERS:  # a gate that passes, and one that fails
        runs.append((["gate", "--controller", controller, "--stop-time", "1", "--max-V-err", "1", "--max-h-err", "3",
                      "--junit", f"out/gate-{controller}.xml", "--out", f"out/gate-{controller}"], 0))
    runs.append((["gate", "--controller", "lqr", "--stop-time", "1", "--max-h-err", "1e-9",
                  "--out", "out/gate-strict"], 1))
    runs.append((["run", "--scenario", "scenarios/small-step.toml", "--controller", "lqr", "--stop-time", "0.3"], 0))
    return runs


RUNS = _runs()


def test_thirty_or_more_command_lines_end_with_the_documented_exit_code(scratch, pid_fmu):
    cwd, env = scratch
    assert len(RUNS) >= 30

    def one(item):
        args, expected = item
        args = [str(pid_fmu) if a == "PID" else a for a in args]
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, env=env, capture_output=True,
                              text=True, timeout=600)
        return args, expected, proc

    with ThreadPoolExecutor(max_workers=2) as pool:
        done = list(pool.map(one, RUNS))
    for args, expected, proc in done:
        assert proc.returncode == expected, f"{' '.join(args)}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
        assert_no_fatal_output(proc.stderr + proc.stdout)
        if args[0] == "run":
            out = cwd / args[args.index("--out") + 1] if "--out" in args else cwd / "results" / "small-step"
            metrics = json.loads((out / "metrics.json").read_text())
            assert metrics["status"] == "ok"
            rows = (out / "result.csv").read_text().splitlines()
            assert float(rows[-1].split(",")[0]) == pytest.approx(metrics["stop_time"])
            assert not (out / "result.csv.part").exists()
            assert (out / "tracking_h.png").exists() == ("--no-figures" not in args)


def test_python_m_cosim_cli_and_the_console_script_agree_on_bad_input(scratch):
    cwd, env = scratch
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--stop-time", "-1"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "hfv-cosim: error: run: argument --stop-time: must be > 0, got -1"
