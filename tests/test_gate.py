"""hfv-cosim gate: pass and fail with JUnit XML; every bundled controller is gated on the nominal scenario."""

from __future__ import annotations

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
    assert cases[1].find("failure") is not None  # no bound holds for a run that stopped


def test_gate_without_bounds_is_a_usage_error(cli_env, capsys):
    assert main(["gate", "--controller", "lqr"]) == 2
    assert "gate needs at least one bound" in capsys.readouterr().err
