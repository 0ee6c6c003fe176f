"""A controller that fails in an ordinary way is explained as well as one that crashes.

An exception in a Python FMU's `do_step` is reported with its type, its text and the line of the
FMU's own file; a NaN output is the producing FMU's error, not the consumer's; a gate after an
Error judges no bound and calls no loop unstable; margin trials are never shorter than the
stability criterion needs. Every case through the real command line, with real FMUs.
"""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from cosim.engine.master import Component, Master, System

from .conftest import ROOT, assert_no_fatal_output

RAISED = "RuntimeError: deliberate failure at t=0.2000 (hfv_test_raise_controller.py:79 in do_step)"
NAN = "controller output Phi = nan at t = 0.201 s"


def cli(cwd: Path, env: dict, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The command line in a process of its own, as a user or a CI job runs it."""
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert_no_fatal_output(proc.stdout + proc.stderr)
    return proc


def error_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.startswith("hfv-cosim:")]


def test_an_exception_in_do_step_is_named_with_its_text_and_the_line_of_the_fmus_file(test_fmu, scratch):
    cwd, env = scratch
    fmu = test_fmu("hfv_test_raise_controller")
    proc = cli(cwd, env, "run", "--controller", str(fmu), "--stop-time", "1", "--out", "out", "--no-figures")
    assert proc.returncode == 1
    [line] = error_lines(proc)
    assert RAISED in line and "controller" in line and "fmi2DoStep" in line, line
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "error" and RAISED in m["reason"]
    assert m["fault"]["fmu"] == "controller" and m["fault"]["call"] == "fmi2DoStep" and RAISED in m["fault"]["message"]
    assert m["fault"]["python"] is True
    assert any("deliberate failure" in entry for entry in m["log"])  # pythonfmu's own log line is kept too


def test_a_gate_after_an_exception_gives_its_text_and_judges_no_bound(test_fmu, scratch):
    cwd, env = scratch
    proc = cli(cwd, env, "gate", "--controller", str(test_fmu("hfv_test_raise_controller")), "--stop-time", "1",
               "--max-V-err", "0.35", "--max-h-err", "3", "--junit", "gate.xml", "--out", "g")
    assert proc.returncode == 1
    suite = ET.parse(cwd / "gate.xml").getroot().find("testsuite")
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    failure = cases["run completes"].find("failure")
    assert failure.get("type") == "error" and RAISED in failure.get("message")
    for name in ("max |V~| <= 0.35", "max |h~| <= 3"):  # values within their bound, but after an Error: no verdict
        skipped = cases[name].find("skipped")
        assert cases[name].find("failure") is None and skipped is not None
        assert skipped.get("message").startswith("not judged: the run ended in error at t = 0.2 s"), skipped.get(
            "message")
    assert "SKIP  max |V~| <= 0.35: not judged" in proc.stdout


def test_check_controller_names_the_exception_of_its_smoke_run(test_fmu, scratch):
    cwd, env = scratch
    proc = cli(cwd, env, "check-controller", str(test_fmu("hfv_test_raise_controller")))
    assert proc.returncode == 1
    assert RAISED in proc.stdout, proc.stdout


@pytest.mark.parametrize("scheme", ["gauss-seidel", "jacobi"])
def test_a_nan_output_is_the_error_of_the_fmu_that_produced_it(test_fmu, scratch, scheme):
    cwd, env = scratch
    proc = cli(cwd, env, "run", "--controller", str(test_fmu("hfv_test_nan_controller")), "--stop-time", "1",
               "--scheme", scheme, "--out", "out", "--no-figures")
    assert proc.returncode == 1
    [line] = error_lines(proc)
    assert NAN in line and "plant" not in line.split(NAN)[0], line  # the plant refused it; the controller made it
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "error" and m["fault"]["fmu"] == "controller" and m["fault"]["variable"] == "Phi"


def test_a_nan_that_no_fmu_refuses_is_found_between_chunks_and_blamed_on_its_producer(test_fmu):
    """The NaN controller alone, its outputs recorded and fed to nobody: found in the recorded rows."""
    fmu = test_fmu("hfv_test_nan_controller")
    master = Master(System([Component("controller", fmu)], [], record=["controller.Phi", "controller.delta_e"]))
    result = master.run(1.0, 0.001)
    assert result.status == "error" and result.reason.startswith(NAN), result.reason
    assert result.fault["fmu"] == "controller" and result.fault["variable"] == "Phi"
    first = np.flatnonzero(np.isnan(result.series("controller.Phi")))[0]
    assert result.time[first] == pytest.approx(0.201)  # the reason names the first row that had it


def test_a_margin_gate_refuses_margin_trials_shorter_than_the_criterion_needs(scratch, tmp_path):
    cwd, env = scratch
    proc = cli(cwd, env, "gate", "--controller", "lqr", "--stop-time", "2", "--min-delay-margin-ms", "10",
               "--junit", "gate.xml")
    assert proc.returncode == 2 and not (cwd / "gate.xml").exists()
    [line] = error_lines(proc)
    assert "--stop-time 2 gives margin trials of 2 s, shorter than the 20 s" in line, line
    proc = cli(cwd, env, "margins", "--controller", "lqr", "--stop-time", "5")
    assert proc.returncode == 2
    [line] = error_lines(proc)
    assert "the stop time 5 s gives margin trials of 5 s" in line, line


def test_a_margin_gate_after_an_error_runs_no_trial_and_says_the_run_ended_in_error(test_fmu, scratch):
    cwd, env = scratch
    proc = cli(cwd, env, "gate", "--controller", str(test_fmu("hfv_test_raise_controller")), "--stop-time", "20",
               "--min-delay-margin-ms", "10", "--junit", "gate.xml")
    assert proc.returncode == 1
    suite = ET.parse(cwd / "gate.xml").getroot().find("testsuite")
    for case in suite.iter("testcase"):
        if "margin" in case.get("name"):
            message = case.find("skipped").get("message")
            assert message.startswith("not run: the run ended in error") and "unstable" not in message, message
            assert RAISED in message


def test_the_wrapping_keeps_a_callbacks_signature_and_is_undone_on_request(tmp_path):
    from cosim.engine import python_faults

    (tmp_path / "slavemodule.txt").write_text("hfv_test_wrapped_slave")
    module = type(sys)("hfv_test_wrapped_slave")

    class Slave:
        instance_name = "wrapped"

        def do_step(self, current_time, step_size):
            if current_time > 1:
                raise ValueError(f"bad step at {current_time}")
            return True

        @staticmethod
        def terminate():
            return "static"

    module.Slave = Slave
    sys.modules[module.__name__] = module
    try:
        plain = Slave.do_step
        assert python_faults.watch(str(tmp_path), "Slave")
        assert Slave.do_step is not plain and Slave.terminate() == "static"  # a staticmethod is left alone
        s = Slave()
        assert s.do_step(0.0, 0.1) and s.do_step(current_time=0.5, step_size=0.1)  # keywords work as before
        with pytest.raises(ValueError):
            s.do_step(2.0, 0.1)
        assert python_faults.take("wrapped").startswith("ValueError: bad step at 2.0 (")
        python_faults.set_active(False)
        assert Slave.do_step is plain
    finally:
        python_faults.set_active(True)
        python_faults.forget("wrapped")
        del sys.modules[module.__name__]
