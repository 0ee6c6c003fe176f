"""hfv-cosim gate: pass and fail with JUnit XML; every bundled controller is gated on the nominal scenario."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import pytest

from cosim.cli import main

TABLE_I = ["--max-V-err", "0.35", "--max-h-err", "2"]  # the tight sides of the paper's bounds for SACD


def junit(path):
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    suite = root.find("testsuite")
    cases = suite.findall("testcase")
    assert int(suite.get("tests")) == len(cases) and all(c.get("name") and c.get("classname") for c in cases)
    assert int(suite.get("failures")) == sum(c.find("failure") is not None for c in cases)
    return suite, cases


@pytest.mark.parametrize("controller", ["sacd", "sacd-improved", "nbc", "lqr"])
def test_every_bundled_controller_passes_the_nominal_gate(cli_env, controller, capsys):
    report = cli_env / f"{controller}.xml"
    assert main(["gate", "--controller", controller, *TABLE_I, "--junit", str(report)]) == 0
    suite, cases = junit(report)
    assert suite.get("failures") == "0" and [c.get("name") for c in cases] == [
        "run completes", "max |V~| <= 0.35", "max |h~| <= 2"]
    assert f"gate {controller} on nominal: passed" in capsys.readouterr().out


def test_gate_fails_when_a_bound_is_exceeded(cli_env, capsys):
    report = cli_env / "tight.xml"
    code = main(["gate", "--controller", "lqr", "--scenario", "small-step", "--max-V-err", "0.001",
                 "--max-h-err", "1", "--junit", str(report)])
    assert code == 1
    suite, cases = junit(report)
    failed = [c for c in cases if c.find("failure") is not None]
    assert [c.get("name") for c in failed] == ["max |V~| <= 0.001"]
    assert "max |V~| = 0.01067" in failed[0].find("failure").get("message")
    assert "FAILED" in capsys.readouterr().out


def test_gate_fails_when_the_run_does_not_complete(cli_env, test_fmu):
    report = cli_env / "discard.xml"
    code = main(["gate", "--controller", str(test_fmu("hfv_test_discarding_controller")), "--scenario", "small-step",
                 "--max-V-err", "1", "--junit", str(report)])
    assert code == 1
    _, cases = junit(report)
    assert "discard" in cases[0].find("failure").get("message")
    # a bound is not judged on a run that stopped: neither held nor broken
    assert cases[1].find("failure") is None and "not judged" in cases[1].find("skipped").get("message")


def test_gate_without_bounds_is_a_usage_error(cli_env, capsys):
    assert main(["gate", "--controller", "lqr"]) == 2
    assert "gate needs at least one bound" in capsys.readouterr().err


def test_the_step_time_gate_judges_the_p99_and_with_a_flag_the_max(cli_env, test_fmu, capsys):
    fmu = str(test_fmu("hfv_test_stall_controller"))  # one 5 ms step at t = 0.2 s, the others cheap
    common = ["gate", "--controller", fmu, "--scenario", "small-step", "--stop-time", "1", "--max-step-us",
              "controller=2500"]
    assert main([*common, "--junit", "p99.xml"]) == 0
    _, cases = junit(cli_env / "p99.xml")
    assert [c.get("name") for c in cases] == ["run completes", "controller doStep p99 <= 2500 µs"]
    assert "within the bound of 2500 µs (p99)" in cases[1].find("system-out").text
    assert main([*common, "--max-step-includes-max", "--junit", "max.xml"]) == 1
    suite, cases = junit(cli_env / "max.xml")
    failure = cases[1].find("failure")
    assert suite.get("failures") == "1" and cases[1].get("name") == "controller doStep p99 and max <= 2500 µs"
    assert "at t = 0.2 s" in failure.get("message") and "exceeds the bound of 2500 µs" in failure.get("message")
    assert "FAILED" in capsys.readouterr().out


def test_the_step_time_gate_fails_a_frame_that_never_fits_and_passes_a_generous_bound(cli_env, test_fmu):
    fmu = str(test_fmu("hfv_test_slow_controller"))  # 3 ms of CPU time in every step
    common = ["gate", "--controller", fmu, "--scenario", "small-step", "--stop-time", "0.3"]
    assert main([*common, "--max-step-us", "controller=2000", "--junit", "slow.xml"]) == 1
    _, cases = junit(cli_env / "slow.xml")
    message = cases[1].find("failure").get("message")
    assert re.search(r"p99 \d+(\.\d+)? ms", message) and "exceeds the bound of 2000" in message  # 3 ms or more
    assert main([*common, "--max-step-us", "controller=1e6", "--max-step-us", "plant=1e6"]) == 0


@pytest.mark.parametrize("bound, message", [
    ("nosuch=5", "has no FMU 'nosuch' (it has plant, reference, controller)"),
    ("controller=fast", "expects NAME=MICROSECONDS"), ("controller=-1", "with a positive number"),
    ("=5", "the FMU name is missing"), ("controller", "expects NAME=MICROSECONDS"),
    ("controller=5 --max-step-us controller=9", "controller is given twice (5 and 9 µs)")])
def test_a_bad_step_time_bound_is_refused_before_anything_runs(cli_env, bound, message, capsys):
    flags = [x for b in bound.split(" --max-step-us ") for x in ("--max-step-us", b)]
    assert main(["gate", "--controller", "lqr", *flags, "--out", "bad"]) == 2
    assert message in capsys.readouterr().err and not (cli_env / "bad").exists()
