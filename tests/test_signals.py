"""SIGTERM and SIGHUP stop every command as Ctrl-C does, within 2 s and with every file written; a signal
sent to the simulation process from outside is reported as such; a run that makes no progress says so.

Real commands in their own processes, real signals, real FMUs: the 'slow' test controller computes
3 ms per step (a run that is only slow), the 'hang' one sleeps for an hour in its step at 0.5 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from .conftest import assert_no_fatal_output

TERM_EXIT = 128 + signal.SIGTERM


def start(cwd: Path, env: dict, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(condition, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < end, "the command never got that far"
        time.sleep(0.05)


def stepping(out: Path):
    """True once the run has recorded rows (its result.csv.part has more than its header)."""
    def check() -> bool:
        part = out / "result.csv.part"
        return part.exists() and part.read_text().count("\n") > 2
    return check


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> tuple[int, str, str, float]:
    """Send `sig` and wait for the end: (exit code, stdout, stderr, seconds it took)."""
    t0 = time.monotonic()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    seconds = time.monotonic() - t0
    assert_no_fatal_output(out + err)
    return proc.returncode, out, err, seconds


def lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("hfv-cosim:")]


@pytest.fixture
def temp_env(scratch, tmp_path):
    """The scratch directory and an environment whose temporary directory the test can look into."""
    cwd, env = scratch
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    return cwd, dict(env, TMPDIR=str(tmp)), tmp


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_a_run_at_its_next_communication_point_with_every_file(test_fmu, temp_env, sig):
    cwd, env, tmp = temp_env
    proc = start(cwd, env, "run", "--controller", str(test_fmu("hfv_test_slow_controller")), "--out", "out")
    wait_for(stepping(cwd / "out"))
    code, out, err, seconds = stop(proc, sig)
    assert code == 128 + sig and seconds < 2.0, (code, seconds, err)
    [line] = lines(err)
    name = signal.Signals(sig).name
    assert line.startswith(f"hfv-cosim: the run was terminated: stopped by {name} at t = "), line
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "terminated" and m["reason"].startswith(f"stopped by {name}")
    assert not (cwd / "out" / "result.csv.part").exists()
    rows = (cwd / "out" / "result.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == pytest.approx(m["end_time"]) and m["end_time"] > 0
    assert list(tmp.iterdir()) == []  # the run's supervision folder and unpacked FMUs went with it


def test_sigterm_to_a_run_hung_in_an_fmu_stops_it_within_2_s_and_keeps_its_rows(test_fmu, temp_env):
    cwd, env, tmp = temp_env
    proc = start(cwd, env, "run", "--controller", str(test_fmu("hfv_test_hanging_controller")), "--out", "out")
    wait_for(lambda: (cwd / "out" / "result.csv.part").exists())
    time.sleep(2.0)  # in the hour-long sleep of its step from 0.5 s (the first 0.5 s take a tenth of a second)
    code, out, err, seconds = stop(proc)
    assert code == TERM_EXIT and seconds < 2.0, (code, seconds, err)
    [line] = lines(err)
    assert "controller in fmi2DoStep from t = 0.5 s: stopped by SIGTERM to hfv-cosim" in line, line
    assert "result.csv holds the rows to t = 0.5 s" in line
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "terminated" and m["fault"]["fmu"] == "controller"
    assert (cwd / "out" / "result.csv").read_text().splitlines()[-1].startswith("0.5,")
    assert list(tmp.iterdir()) == []


def test_sigterm_to_the_simulation_process_is_reported_as_a_signal_from_outside(test_fmu, temp_env):
    cwd, env, tmp = temp_env
    proc = start(cwd, env, "run", "--controller", str(test_fmu("hfv_test_slow_controller")), "--out", "out",
                 "--no-figures")
    wait_for(stepping(cwd / "out"))
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    assert len(children) == 1
    os.kill(int(children[0]), signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1  # the command itself was not signalled: its run ended early
    [line] = lines(err)
    assert "the simulation process was sent SIGTERM from outside hfv-cosim" in line and "crashed" not in line, line
    assert json.loads((cwd / "out" / "metrics.json").read_text())["status"] == "terminated"


def test_sigterm_to_a_gate_writes_its_junit_report_with_what_it_did_not_judge(test_fmu, temp_env):
    cwd, env, tmp = temp_env
    proc = start(cwd, env, "gate", "--controller", str(test_fmu("hfv_test_slow_controller")), "--max-V-err", "0.35",
                 "--max-h-err", "3", "--junit", "gate.xml", "--out", "g")
    wait_for(stepping(cwd / "g"))
    code, out, err, seconds = stop(proc)
    assert code == TERM_EXIT and seconds < 2.0, (code, seconds, err)
    suite = ET.parse(cwd / "gate.xml").getroot().find("testsuite")
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    for name in ("run completes", "max |V~| <= 0.35", "max |h~| <= 3"):
        error = cases[name].find("error")
        assert error is not None and error.get("type") == "terminated", name
    assert len(lines(err)) == 1, err


@pytest.mark.parametrize("command", ["compare", "campaign", "margins", "check-controller"])
def test_sigterm_stops_every_other_command_within_2_s_in_one_line(test_fmu, temp_env, command):
    cwd, env, tmp = temp_env
    slow = str(test_fmu("hfv_test_slow_controller"))
    args = {"compare": ["compare", "--controllers", f"lqr,{slow}", "--stop-time", "2", "--out", "c"],
            "campaign": ["campaign", "--controller", slow, "--samples", "2", "--stop-time", "2", "--workers", "1",
                         "--out", "camp"],
            "margins": ["margins", "--controller", slow, "--channel", "delta_e", "--workers", "1", "--out", "m"],
            "check-controller": ["check-controller", slow]}[command]
    proc = start(cwd, env, *args)
    if command == "compare":  # until the slow controller's run steps
        wait_for(stepping(cwd / "c" / "runs" / "SlowController"), timeout=90)
    else:  # until a simulation process steps the slow controller (a supervision folder with its FMUs unpacked)
        wait_for(lambda: any(any((d / "fmus").glob("*")) for d in tmp.rglob("hfv-cosim-run-*")), timeout=90)
        time.sleep(1.0)
    code, out, err, seconds = stop(proc)
    assert code == TERM_EXIT and seconds < 2.0, (code, seconds, err)
    assert len(lines(err)) == 1, err
    if command == "compare":
        assert "terminated" in (cwd / "c" / "comparison.csv").read_text()
    if command == "campaign":
        assert (cwd / "camp" / "campaign.json").exists()  # the same command resumes it
    if command == "margins":
        assert json.loads((cwd / "m" / "margins.json").read_text())["interrupted"]


def test_a_run_without_progress_says_where_it_is_at_growing_intervals(test_fmu, scratch):
    cwd, env = scratch
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--controller",
                           str(test_fmu("hfv_test_hanging_controller")), "--timeout", "4.5", "--out", "out",
                           "--no-figures"], cwd=cwd, env=dict(env, HFV_COSIM_STALL_SECONDS="1"), capture_output=True,
                          text=True, timeout=120)
    stalls = [line for line in proc.stderr.splitlines() if "no progress for" in line]
    assert [line.split("no progress for ")[1].split(" s:")[0] for line in stalls] == ["1", "2", "4"], proc.stderr
    assert all(line.endswith(": controller in fmi2DoStep from t = 0.5 s") for line in stalls)
    assert proc.returncode == 1 and "timed out" in proc.stderr.splitlines()[-1]


def test_compare_passes_on_where_a_run_without_progress_is(test_fmu, scratch):
    cwd, env = scratch
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "compare", "--controllers",
                           str(test_fmu("hfv_test_hanging_controller")), "--stop-time", "1", "--timeout", "2.5",
                           "--out", "c"], cwd=cwd, env=dict(env, HFV_COSIM_STALL_SECONDS="1"), capture_output=True,
                          text=True, timeout=120)
    stalls = [line for line in proc.stderr.splitlines() if "no progress for" in line]
    assert stalls and stalls[0] == ("hfv-cosim: compare: HangingController: no progress for 1 s: controller in "
                                    "fmi2DoStep from t = 0.5 s"), proc.stderr


def test_compare_has_a_default_time_limit_per_run():
    from cosim.cli import GATE_TIMEOUT, make_parser

    assert make_parser().parse_args(["compare"]).timeout == GATE_TIMEOUT
