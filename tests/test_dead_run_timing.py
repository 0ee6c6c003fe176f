"""A run whose simulation process died still reports the step timing of every step it completed.

The FMUs run in a forked child (cosim/engine/supervisor.py) that keeps its step timing in shared memory
(cosim/engine/timing.py, TimingBoard): when it crashes, is killed or runs out of time, metrics.json's
`step_timing` holds every FMU's steps up to the death, marked partial. Real runs with real misbehaving
FMUs through the real command line; and the board itself, folded in real child processes that die at any
step, against the timing of the same durations folded whole.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.engine.timing import CHANNELS, CHUNK, StepTimes, TimingBoard
from .conftest import ROOT, assert_no_fatal_output
from .fmus.fault_fmu import build_fault_fmu, controller_variables, copy_variables

FMUS = ("reference", "controller", "plant")  # the bundled system's, in its Gauss-Seidel order
TRIM_INPUTS = {"V": 7700.0, "h": 85000.0, "gamma": 0.0, "theta": 0.0287262, "Q": 0.0, "V_ref": 7700.0,
               "V_ref_dot": 0.0, "h_ref": 85000.0, "h_ref_dot": 0.0, "h_ref_ddot": 0.0}
TRIM_OUTPUTS = {"Phi": 0.268061, "delta_e": 0.21892}
FAULT_STEP = 200  # every fault FMU here faults in its step from t = 0.2 s, the 201st at 1 ms


def cli(cwd: Path, env: dict, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def crashing(test_fmu, plant_fmu, tmp_path_factory) -> dict[str, tuple[str, str | None]]:
    """(controller, scenario or None) of a run whose FMU segfaults in its step from t = 0.2 s: a Python
    controller, a native one, and a native plant (the last FMU of the order)."""
    d = tmp_path_factory.mktemp("crashing")
    native = build_fault_fmu(d, "NativeSegvController", controller_variables(TRIM_INPUTS, TRIM_OUTPUTS), "segv")
    outputs = [v.name for v in read_model_description(str(plant_fmu)).modelVariables
               if v.type == "Real" and v.start is None]
    at_zero = simulate_fmu(str(plant_fmu), stop_time=0.001, output=outputs, output_interval=0.001)
    plant = build_fault_fmu(d, "CrashingPlant", copy_variables(plant_fmu, {n: float(at_zero[n][0]) for n in outputs}),
                            "segv")
    (d / "scenarios").mkdir()
    for f in (ROOT / "scenarios").glob("*.toml"):
        (d / "scenarios" / f.name).write_text(f.read_text())
    system = d / "scenarios" / "hfv-system.toml"
    system.write_text(system.read_text().replace('plant = "builtin:plant"', f'plant = "{plant}"'))
    return {"python-segv": (str(test_fmu("hfv_test_segv_controller")), None),
            "native-segv": (str(native), None),
            "plant-segv": ("lqr", str(d / "scenarios" / "nominal.toml"))}


@pytest.mark.parametrize("name", ["python-segv", "native-segv", "plant-segv"])
def test_a_run_whose_fmu_segfaults_mid_run_reports_every_fmus_step_timing_up_to_the_death(name, crashing, scratch):
    controller, scenario = crashing[name]
    cwd, env = scratch
    proc = cli(cwd, env, "run", "--controller", controller, *(["--scenario", scenario] if scenario else []),
               "--stop-time", "2", "--out", "out", "--no-figures")
    assert proc.returncode == 1, proc.stderr
    assert "SIGSEGV" in proc.stderr
    assert_no_fatal_output(proc.stdout)
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "crashed"
    assert set(m["step_timing"]) == set(FMUS) and "histogram" in m["step_timing_method"]
    for fmu in FMUS:
        s = m["step_timing"][fmu]["doStep"]
        # Every step before the one it died in, and none after: the FMUs before the faulting one in the order
        # completed their call of the fatal step too, but a step counts once all of its calls are done.
        assert s["count"] == FAULT_STEP, (fmu, s)
        assert 0 < s["min_us"] <= s["p50_us"] <= s["p99_us"] <= s["max_us"]
        assert 0 <= s["max_at"] < FAULT_STEP * 0.001
        assert m["step_timing"][fmu]["set/get"]["count"] == FAULT_STEP
    assert m["step_timing_partial"] is True
    assert m["step_timing_to"] == pytest.approx(0.2)
    assert "doStep" in proc.stdout and "p99" in proc.stdout  # the summary prints them as for a whole run


def test_a_run_killed_after_its_time_limit_reports_the_step_timing_of_the_steps_before_it_hung(test_fmu, scratch):
    cwd, env = scratch
    proc = cli(cwd, env, "run", "--controller", str(test_fmu("hfv_test_spin_controller")), "--stop-time", "2",
               "--timeout", "2", "--out", "out", "--no-figures")
    assert proc.returncode == 1, proc.stderr
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "timeout"
    assert [m["step_timing"][f]["doStep"]["count"] for f in FMUS] == [FAULT_STEP] * 3
    assert m["step_timing_partial"] is True and m["step_timing_to"] == pytest.approx(0.2)


def test_a_run_that_ends_early_by_itself_is_marked_partial_and_a_whole_run_is_not(test_fmu, lqr_fmu, scratch):
    cwd, env = scratch
    proc = cli(cwd, env, "run", "--controller", str(test_fmu("hfv_test_discarding_controller")), "--stop-time", "1",
               "--out", "discard", "--no-figures")
    assert proc.returncode == 1, proc.stderr
    m = json.loads((cwd / "discard" / "metrics.json").read_text())
    assert m["status"] == "discard"
    assert m["step_timing_partial"] is True and m["step_timing_to"] == pytest.approx(0.5)
    assert m["step_timing"]["controller"]["doStep"]["count"] == 500  # the step it refused is no step made
    proc = cli(cwd, env, "run", "--controller", "lqr", "--stop-time", "0.3055", "--out", "whole", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    m = json.loads((cwd / "whole" / "metrics.json").read_text())
    assert m["step_timing_partial"] is False and m["step_timing_to"] == 0.3055
    assert m["step_timing"]["plant"]["doStep"]["count"] == m["steps"] == 306  # the last one shorter


# -- the board, in child processes that die at any step ----------------------------------------------------------

def _child(board: TimingBoard, names: list[str], durations: np.ndarray, chunks: list[int], paced: bool,
           die_at: int) -> None:
    """In a forked child: time len(durations) steps as the master's loop does, chunk by chunk (stores of a step's
    entries, then the fold between chunks), and die with os._exit before step `die_at`'s stores."""
    board.attach()
    times = StepTimes(names, 1.0 if paced else None, last=(len(durations) - 1, 0.001))
    rows = [times.row((f, c)) for f in names for c in CHANNELS]
    frame = [times.row(("frame", c)) for c in ("lateness", "end_late", "cpu")] if paced else []
    k, half = 0, 0
    for size in chunks:
        for j in range(size):
            if k + j == die_at:
                os._exit(0)
            for r, row in enumerate(rows):
                row[half * CHUNK + j] = int(durations[k + j, r])
            for row in frame:
                row[half * CHUNK + j] = int(durations[k + j, 0])
        (times.later if paced else times.fold)(size, k, 0.0, 0.001, half)
        k, half = k + size, 1 - half
    times.finish()
    os._exit(0)


def _chunks(n: int, sizes: list[int]) -> list[int]:
    out, k = [], 0
    for s in sizes or [CHUNK]:
        if k >= n:
            break
        out.append(min(s, n - k))
        k += out[-1]
    while k < n:
        out.append(min(CHUNK, n - k))
        k += out[-1]
    return out


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=1, max_value=3 * CHUNK), st.lists(st.integers(min_value=1, max_value=CHUNK), max_size=8),
       st.booleans(), st.floats(min_value=0.0, max_value=1.0), st.integers(min_value=0, max_value=2 ** 32 - 1))
def test_the_board_recovers_exactly_the_timing_of_the_steps_a_child_completed_before_it_died(n, sizes, paced, where,
                                                                                           seed):
    names = ["a", "b"]
    durations = np.random.default_rng(seed).integers(1, 10 ** 7, size=(n, 2 * len(names)))
    chunks = _chunks(n, sizes)
    die_at = min(n, int(where * (n + 1)))  # n: it completed every step (and died before delivering)
    board = TimingBoard.shared()
    try:
        pid = os.fork()
        if pid == 0:
            try:
                _child(board, names, durations, chunks, paced, die_at)
            finally:
                os._exit(1)
        os.waitpid(pid, 0)
        got = board.recover(0.0, 0.001)  # the run's start and step, for a death before the first fold
    finally:
        board.close()
    expected = StepTimes(names, 1.0 if paced else None, last=(n - 1, 0.001))
    for k0 in range(0, die_at, CHUNK):
        m = min(CHUNK, die_at - k0)
        expected.buffer[:2 * len(names), :m] = durations[k0:k0 + m].T
        if paced:
            expected.buffer[2 * len(names):, :m] = durations[k0:k0 + m, 0]
        expected.fold(m, k0, 0.0, 0.001, 0)
    assert got is not None and got.n == die_at
    assert got.summary() == expected.summary()
    assert got.coverage(0.0, 0.001, n * 0.001) == expected.coverage(0.0, 0.001, n * 0.001)
    assert got.coverage(0.0, 0.001, n * 0.001)["step_timing_partial"] == (die_at < n)
    if paced:
        assert (got.frames, got.overruns, got.longest_overruns) == (expected.frames, expected.overruns,
                                                                   expected.longest_overruns)


def test_a_board_no_run_claimed_recovers_nothing():
    board = TimingBoard.shared()
    try:
        assert board.recover() is None
    finally:
        board.close()



def test_a_gate_fails_a_dead_runs_steps_that_exceed_a_bound_and_does_not_pass_those_within_it(crashing, scratch):
    cwd, env = scratch
    proc = cli(cwd, env, "gate", "--controller", crashing["native-segv"][0], "--stop-time", "2", "--max-step-us",
               "controller=1e6", "--max-step-us", "plant=0.001", "--junit", "gate.xml")
    assert proc.returncode == 1, proc.stderr
    lines = {line.split(":")[0].strip(): line for line in proc.stdout.splitlines() if "doStep p99 <=" in line}
    within = lines["SKIP  controller doStep p99 <= 1e+06 µs"]
    assert "not judged: the run crashed in a step that was never timed" in within
    assert within.endswith(f"over {FAULT_STEP} steps (to t = 0.2 s, where the run crashed): within the bound of 1e+06 µs")
    assert "exceeds the bound of 0.001 µs (p99)" in lines["FAIL  plant doStep p99 <= 0.001 µs"]
    junit = (cwd / "gate.xml").read_text()
    assert 'errors="1"' in junit and 'failures="1"' in junit and 'skipped="1"' in junit
