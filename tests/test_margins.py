"""hfv-cosim margins: the search, the stability criterion, and a whole run on the LQR loop."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.cli import main
from cosim.jobs.margins import Criterion, Search


def drive(search: Search, threshold: float) -> dict:
    """Run a search against a loop that is stable exactly below `threshold` (in the search's unit)."""
    while (value := search.propose()) is not None:
        stable = abs(value) < abs(threshold)
        search.feed(value, stable, "" if stable else "beyond the threshold")
        search.trials.append({"value": value, "stable": stable})
    return search.result()


@settings(max_examples=60, deadline=None)
@given(threshold=st.floats(0.05, 19.9), kind=st.sampled_from(["gain_up", "gain_down", "delay"]))
def test_the_search_finds_a_known_threshold_to_its_tolerance(threshold, kind):
    sign = -1.0 if kind == "gain_down" else 1.0
    result = drive(Search("delta_e", kind, sign * 6.0, sign * 20.0, 0.1), sign * threshold)
    assert not result["beyond_range"]
    assert abs(result["margin"]) < threshold <= abs(result["first_unstable"])
    assert abs(result["first_unstable"] - result["margin"]) <= 0.1
    assert result["trials"] <= 12  # a bracket of doublings, then bisections


def test_a_loop_stable_over_the_whole_range_is_reported_beyond_it_not_as_a_number():
    up = drive(Search("Phi", "gain_up", 6.0, 20.0, 0.1), 1e9)
    down = drive(Search("Phi", "gain_down", -6.0, -20.0, 0.1), -1e9)
    assert up["beyond_range"] and up["text"] == "> 20 dB" and up["first_unstable"] is None
    assert down["beyond_range"] and down["text"] == "< -20 dB"


@pytest.mark.parametrize("row, stable", [
    ({"status": "discard", "reason": "left the envelope"}, False),
    ({"status": "ok", "envelopes": {"h": [2.0, 1.9], "V": [0.1, 0.05], "Q": [1e-3, 9e-4]}}, True),  # decaying
    ({"status": "ok", "envelopes": {"h": [2.0, 3.5], "V": [0.1, 0.05], "Q": [1e-3, 9e-4]}}, False),  # growing
    ({"status": "ok", "envelopes": {"h": [0.01, 0.2], "V": [0.001, 0.004], "Q": [1e-6, 5e-5]}}, True),  # noise level
    ({"status": "ok", "envelopes": {"h": [2.0, None], "V": [0.1, 0.05], "Q": [1e-3, 9e-4]}}, False),  # not finite
])
def test_the_criterion_calls_growth_unstable_and_decay_or_noise_stable(row, stable):
    assert Criterion().judge(row)[0] is stable


NOMINAL = {"V": [0.002, 0.001], "h": [0.1, 0.08], "Q": [1e-5, 8e-6]}


@pytest.mark.parametrize("late_q, early_q, stable", [
    (5e-4, 5.2e-4, False),  # sustained, 60 times the nominal loop's late envelope: a limit cycle
    (5e-5, 5.2e-5, True),  # sustained, but below the pitch-rate floor
    (5e-4, 6e-4, True),  # shrinking by more than 10 %: a decaying oscillation, however large
])
def test_a_sustained_oscillation_far_above_the_nominal_loop_is_unstable(late_q, early_q, stable):
    row = {"status": "ok", "envelopes": {"V": [0.001, 0.001], "h": [0.08, 0.07], "Q": [early_q, late_q]}}
    assert Criterion().judge(row, NOMINAL)[0] is stable


def test_a_loop_unstable_at_the_first_value_has_a_margin_of_zero():
    result = drive(Search("delta_e", "delay", 1.0, 500.0, 0.1), 0.05)
    assert not result["beyond_range"] and result["margin"] < 0.05 <= result["first_unstable"]


def test_margins_of_the_lqr_elevator_loop_are_found_and_written(build_dir, tmp_path, capsys):
    out = tmp_path / "m"
    code = main(["margins", "--controller", "lqr", "--scenario", "small-step", "--channel", "delta_e",
                 "--stop-time", "20", "--tol-db", "0.5", "--tol-ms", "2", "--workers", "2", "--out", str(out),
                 "--build-dir", str(build_dir)])
    assert code == 0
    summary = json.loads((out / "margins.json").read_text())
    assert set(summary["margins"]) == {"delta_e"} and (out / "margins_delta_e.png").stat().st_size > 10_000
    for kind, m in summary["margins"]["delta_e"].items():
        trials = summary["trials"][f"delta_e.{kind}"]
        stable = [t["value"] for t in trials if t["stable"]]
        assert m["margin"] == (max(stable, key=abs) if stable else 0.0)
        if not m["beyond_range"]:
            tol = 0.5 if m["unit"] == "dB" else 2.0
            assert abs(m["first_unstable"] - m["margin"]) <= tol and m["why_unstable"]
    delay = summary["margins"]["delta_e"]["delay"]
    assert not delay["beyond_range"] and 20.0 < delay["margin"] < 300.0  # the loop fails between 0.1 and 0.2 s
    assert "| delta_e |" in (out / "margins.md").read_text() and "| delta_e |" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--tol-db", "0"], "--tol-db"), (["--channel", "aileron"], "--channel"), (["--max-delay-ms", "-3"], "--max-delay-ms"),
    (["--linear", "--scheme", "jacobi"], "--linear models the Gauss-Seidel loop"),
    (["--linear", "--controller", "sacd"], "--linear: the controller"),
])
def test_bad_margin_options_are_one_error_line(build_dir, capsys, argv, message):
    assert main(["margins", "--build-dir", str(build_dir), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_the_linear_loop_is_continuous_across_whole_frames_of_delay(build_dir, plant_fmu):
    """The fractional-sample delay switches inside the frame: just below, at and just above a whole number
    of frames the closed loop has the same spectral radius (no jump where the delay buffer grows)."""
    from cosim.jobs.linear_margins import SampledLoop

    loop = SampledLoop.from_fmus(plant_fmu, build_dir / "LqrController.fmu", 1e-3)
    for frames in (1, 7):
        radii = [loop.radius("delta_e", 1.0, frames * 1e-3 + d) for d in (-1e-9, 0.0, 1e-9)]
        assert max(radii) - min(radii) < 1e-6, radii
    assert loop.radius("delta_e", 1.0, 0.0) < 1.0 < loop.radius("delta_e", 1.0, 0.2)


def test_co_simulated_lqr_margins_agree_with_the_linear_analysis_within_5_percent(build_dir, tmp_path, capsys):
    out = tmp_path / "lin"
    assert main(["margins", "--controller", "lqr", "--scenario", "small-step", "--stop-time", "30", "--linear",
                 "--workers", "2", "--no-figures", "--out", str(out), "--build-dir", str(build_dir)]) == 0
    summary = json.loads((out / "margins.json").read_text())
    compared = 0
    for channel, diffs in summary["agreement"].items():
        for kind, diff in diffs.items():
            assert diff is None or diff <= 0.05, (channel, kind, summary["margins"][channel][kind],
                                                   summary["linear"][channel][kind])
            compared += diff is not None
    assert compared >= 3  # the finite ones: the elevator's lower gain and delay margins, the fuel's delay margin
    assert "Linear analysis" in capsys.readouterr().out


def test_the_gate_checks_margins_one_junit_case_per_channel_and_margin(build_dir, tmp_path, capsys):
    junit = tmp_path / "gate.xml"
    ok = main(["gate", "--controller", "lqr", "--scenario", "small-step", "--stop-time", "20",
               "--min-gain-margin-db", "6", "--min-delay-margin-ms", "50", "--junit", str(junit),
               "--out", str(tmp_path / "a"), "--build-dir", str(build_dir)])
    assert ok == 0 and junit.read_text().count("<testcase") == 1 + 6 and "<failure" not in junit.read_text()
    failed = main(["gate", "--controller", "lqr", "--scenario", "small-step", "--stop-time", "20",
                   "--min-delay-margin-ms", "120", "--junit", str(junit), "--out", str(tmp_path / "b"),
                   "--build-dir", str(build_dir)])
    text = junit.read_text()
    assert failed == 1 and text.count("<failure") == 1  # the elevator loop fails between 0.1 and 0.2 s of delay
    assert "FAIL  delta_e delay margin >= 120 ms" in capsys.readouterr().out


def test_an_interrupted_search_keeps_the_trials_so_far(build_dir, tmp_path):
    from cosim.engine.interrupt import Interrupt, Interrupted
    from cosim.jobs.margins import find_margins

    stop = Interrupt()

    def after_the_first_round(done, total, note):
        stop.requested = True  # as Ctrl-C would, between two rounds

    with pytest.raises(Interrupted):
        find_margins("small-step", "lqr", ("delta_e",), tmp_path, workers=2, stop_time=20.0, build_dir=build_dir,
                     progress=after_the_first_round, figures=False, interrupt=stop)
    kept = json.loads((tmp_path / "margins.json").read_text())
    assert kept["interrupted"] and all(len(t) == 1 for t in kept["trials"].values())
