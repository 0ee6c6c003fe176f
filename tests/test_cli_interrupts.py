"""Ctrl-C (SIGINT) and SIGKILL at every moment of a real `hfv-cosim` process: documented exit, readable files.

The signal goes to the process as a terminal would send it; the moment is found by
watching the files the run writes (metrics.json appears before instantiation,
result.csv.part when the first row is recorded, the final metrics.json before the figures).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.engine.recording import FLUSH_SECONDS

from .conftest import assert_no_fatal_output


def start(cwd: Path, env: dict, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(what, timeout: float = 120.0, proc: subprocess.Popen | None = None) -> None:
    t0 = time.monotonic()
    while not what():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process ended (exit {proc.returncode}) first:\n{proc.stderr.read()}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.01)


def finish(proc: subprocess.Popen, expected: int = 1) -> tuple[str, str]:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == expected, f"exit {proc.returncode}\n{err[-3000:]}"
    assert_no_fatal_output(out + err)
    return out, err


def status(out_dir: Path) -> str:
    return json.loads((out_dir / "metrics.json").read_text())["status"]


def lines(path: Path) -> int:
    try:
        return path.read_text().count("\n")
    except FileNotFoundError:
        return 0


def read_result(path: Path) -> np.ndarray:
    text = path.read_text()
    assert text.endswith("\n")
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


LONG = ["run", "--controller", "lqr", "--stop-time", "1e9", "--force", "--out", "out"]  # runs until stopped


def test_ctrl_c_while_the_fmus_are_built_stops_cleanly_and_leaves_no_broken_fmu(scratch, tmp_path):
    cwd, env = scratch
    build = tmp_path / "fresh-build"
    env = dict(env, HFV_COSIM_BUILD_DIR=str(build))
    proc = start(cwd, env, "run", "--stop-time", "1", "--out", "out")
    wait_for(lambda: build.exists() and any(build.iterdir()), proc=proc)
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    assert "interrupted while building the FMUs; nothing was simulated" in err
    assert not (cwd / "out" / "result.csv").exists()
    for fmu in build.glob("*.fmu"):
        assert zipfile.ZipFile(fmu).testzip() is None  # whole, or not there
    assert not [p for p in build.iterdir() if p.name.endswith((".part", ".tmp"))]


def test_ctrl_c_during_instantiation_stops_before_anything_is_simulated(scratch, tmp_path):
    cwd, env = scratch
    unpacked = tmp_path / "tmp"  # FMUs are unpacked here just before each is instantiated
    unpacked.mkdir()
    proc = start(cwd, dict(env, TMPDIR=str(unpacked)), *LONG, "--controller", "sacd")
    wait_for(lambda: any(unpacked.rglob("modelDescription.xml")), proc=proc)  # an FMU was unpacked
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    assert "nothing was simulated" in err
    assert status(cwd / "out") == "interrupted"
    assert not list((cwd / "out").glob("result.csv*"))
    assert list(unpacked.iterdir()) == []  # every unpacked FMU removed at exit


def test_ctrl_c_at_the_first_steps_keeps_what_was_recorded(scratch):
    cwd, env = scratch
    proc = start(cwd, env, *LONG, "--controller", "sacd", "--no-figures")
    wait_for(lambda: (cwd / "out" / "result.csv.part").exists(), proc=proc)
    proc.send_signal(signal.SIGINT)
    finish(proc)
    assert status(cwd / "out") == "interrupted"
    data = read_result(cwd / "out" / "result.csv")
    assert data.shape[0] >= 1 and not (cwd / "out" / "result.csv.part").exists()


def test_ctrl_c_mid_run_writes_every_file_and_the_summary_and_exits_1(scratch):
    cwd, env = scratch
    proc = start(cwd, env, *LONG)
    wait_for(lambda: lines(cwd / "out" / "result.csv.part") > 200, proc=proc)
    proc.send_signal(signal.SIGINT)
    out, err = finish(proc)
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "interrupted" and "Ctrl-C" in m["reason"]
    data = read_result(cwd / "out" / "result.csv")
    assert data[-1, 0] == pytest.approx(m["end_time"]) and m["recorded_points"] == data.shape[0]
    assert (cwd / "out" / "tracking_h.png").exists()  # the figures of what was flown
    assert "interrupted" in out and "hfv-cosim: the run was interrupted at t =" in err


def test_ctrl_c_while_the_figures_are_drawn_exits_1_with_the_run_complete(scratch):
    cwd, env = scratch
    proc = start(cwd, env, "run", "--controller", "lqr", "--stop-time", "2", "--out", "out")
    wait_for(lambda: (cwd / "out" / "metrics.json").exists() and status(cwd / "out") != "running", proc=proc)
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    assert status(cwd / "out") == "ok"
    read_result(cwd / "out" / "result.csv")
    assert "interrupted after the run had completed" in err


def test_a_second_ctrl_c_aborts_at_once_and_leaves_readable_files(scratch):
    cwd, env = scratch
    proc = start(cwd, env, *LONG, "--step-times")
    wait_for(lambda: lines(cwd / "out" / "result.csv.part") > 200, proc=proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.2)  # two signals at once may reach the handler as one
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    assert "aborted by a second Ctrl-C" in err
    assert status(cwd / "out") == "interrupted"
    assert read_result(cwd / "out" / "result.csv").shape[0] > 100
    assert read_result(cwd / "out" / "step_times.csv").shape[0] > 0  # renamed from .part too
    assert not list((cwd / "out").glob("*.part"))


def test_sigkill_mid_run_leaves_a_readable_partial_result_up_to_the_last_flush(scratch):
    cwd, env = scratch
    part = cwd / "out" / "result.csv.part"
    proc = start(cwd, env, *LONG, "--no-figures")
    wait_for(lambda: lines(part) > 200, proc=proc)
    time.sleep(2.5 * FLUSH_SECONDS)
    proc.kill()
    killed = time.time()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    data = read_result(part)
    assert np.all(np.diff(data[:, 0]) > 0) and data[-1, 0] > 0
    assert killed - os.stat(part).st_mtime <= FLUSH_SECONDS + 0.5  # nothing older than one flush interval lost
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "running" and "result.csv.part" in m["reason"]  # it says the run never ended


def test_ctrl_c_stops_a_comparison_and_tables_what_there_is(scratch):
    cwd, env = scratch
    proc = start(cwd, env, "compare", "--controllers", "lqr,sacd", "--jobs", "2", "--stop-time", "1e9", "--force",
                 "--out", "cmp")
    runs = cwd / "cmp" / "runs"
    wait_for(lambda: all(lines(runs / c / "result.csv.part") > 100 for c in ("lqr", "sacd")), proc=proc)
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    rows = {r["controller"]: r for r in csv.DictReader((cwd / "cmp" / "comparison.csv").open())}
    assert {r["status"] for r in rows.values()} == {"interrupted"}
    for c in ("lqr", "sacd"):
        assert status(runs / c) == "interrupted"
        read_result(runs / c / "result.csv")
    assert "compare interrupted" in err


def test_ctrl_c_stops_a_campaign_and_the_same_command_resumes_it(scratch):
    cwd, env = scratch
    args = ["campaign", "--controller", "lqr", "--samples", "5", "--workers", "1", "--stop-time", "20",
            "--out", "camp"]
    proc = start(cwd, env, *args)
    wait_for(lambda: lines(cwd / "camp" / "runs.jsonl") >= 1, timeout=300, proc=proc)
    proc.send_signal(signal.SIGINT)
    _, err = finish(proc)
    first = lines(cwd / "camp" / "runs.jsonl")
    assert 1 <= first < 5 and "the same command resumes it" in err
    assert json.loads((cwd / "camp" / "summary.json").read_text())["runs"] == first
    proc = start(cwd, env, *args)
    finish(proc, expected=0)
    rows = [json.loads(x) for x in (cwd / "camp" / "runs.jsonl").read_text().splitlines()]
    assert sorted(r["index"] for r in rows) == list(range(5))  # each run once: nothing lost, nothing twice


@pytest.mark.parametrize("paced", [[], ["--realtime", "--step", "0.002"]], ids=["unpaced", "paced-never-waiting"])
def test_a_slow_controller_s_rows_still_reach_the_file_about_once_a_flush_interval(scratch, test_fmu, paced):
    cwd, env = scratch
    part = cwd / "out" / "result.csv.part"
    fmu = test_fmu("hfv_test_slow_controller")  # 3 ms of CPU time per step: 512 steps take more than 1.5 s
    proc = start(cwd, env, "run", "--controller", str(fmu), "--scenario", "small-step", "--stop-time", "1e6",
                 "--record-every", "1", "--no-figures", "--force", "--out", "out", *paced)
    wait_for(lambda: lines(part) > 1, proc=proc)
    grew, size = [time.monotonic()], part.stat().st_size
    while time.monotonic() - grew[0] < 5.0:
        time.sleep(0.02)
        if part.stat().st_size != size:
            size = part.stat().st_size
            grew.append(time.monotonic())
    proc.kill()
    proc.communicate(timeout=60)
    # Chunks of steps last about a quarter of a second, so a flush comes within that of being due.
    assert len(grew) >= 4 and max(np.diff(grew)) <= FLUSH_SECONDS + 0.45, np.diff(grew)
