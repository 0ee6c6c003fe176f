"""hfv-cosim compare: controllers side by side, each in its own process; failures are rows, not aborts."""

from __future__ import annotations

import csv

import pytest

from cosim.cli import main


@pytest.fixture(scope="module")
def comparison(build_dir, test_fmu, tmp_path_factory):
    import os

    out = tmp_path_factory.mktemp("compare")
    crashing = test_fmu("hfv_test_crashing_controller")
    discarding = test_fmu("hfv_test_discarding_controller")
    old = os.environ.get("HFV_COSIM_BUILD_DIR")
    os.environ["HFV_COSIM_BUILD_DIR"] = str(build_dir)
    try:
        code = main(["compare", "--controllers", f"sacd,nbc,{crashing},lqr,{discarding}", "--stop-time", "2",
                     "--jobs", "2", "--out", str(out)])
    finally:
        if old is None:
            os.environ.pop("HFV_COSIM_BUILD_DIR")
        else:
            os.environ["HFV_COSIM_BUILD_DIR"] = old
    rows = {r["controller"]: r for r in csv.DictReader((out / "comparison.csv").open())}
    return code, out, rows


def test_every_controller_has_a_row_in_order_and_the_failed_runs_make_the_exit_code_1(comparison):
    code, _, rows = comparison
    assert code == 1  # a crashed and a discarded run: the comparison is written, the exit code says so
    assert list(rows) == ["sacd", "nbc", "CrashingController", "lqr", "DiscardingController"]


def test_the_good_runs_are_complete(comparison):
    _, _, rows = comparison
    for name in ("sacd", "nbc", "lqr"):
        r = rows[name]
        assert r["status"] == "ok", r
        assert float(r["V_err_max"]) < 0.35 and float(r["h_err_min"]) > -2
        assert float(r["us_per_step"]) > 0 and float(r["Phi_rms_dev"]) >= 0


def test_a_crash_in_one_run_is_reported_and_the_others_run(comparison):
    _, out, rows = comparison
    crash = rows["CrashingController"]
    assert crash["status"] == "crashed" and "SIGABRT (signal 6)" in crash["reason"]
    assert crash["reason"].startswith("controller in fmi2DoStep from t = 0.5 s")
    assert (out / "runs" / "lqr" / "result.csv").exists()  # the run after the crash happened


def test_a_discard_is_reported_with_its_reason(comparison):
    _, _, rows = comparison
    r = rows["DiscardingController"]
    assert r["status"] == "discard" and "test controller gives up at t = 0.5 s" in r["reason"]


def test_table_and_overlay_figures(comparison):
    _, out, _ = comparison
    md = (out / "comparison.md").read_text()
    assert "| paper: NBC | published | -1 .. 0.4 | -6 .. 10 |" in md
    assert "| paper: SACD | published | -1 .. 0.35 | -2 .. 3 |" in md
    assert ("| CrashingController | crashed: controller in fmi2DoStep from t = 0.5 s: the simulation process died "
            "of SIGABRT (signal 6)") in md
    for png in ("error_V.png", "error_h.png", "iae_V.png", "iae_h.png", "command_Phi.png", "command_delta_e.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def test_a_bad_scenario_fails_before_any_run(cli_env, capsys):
    assert main(["compare", "--scenario", "missing.toml", "--controllers", "lqr"]) == 2
    assert "missing.toml: scenario file not found" in capsys.readouterr().err


def test_each_controller_s_step_time_is_tabled_beside_its_tracking(comparison):
    _, out, rows = comparison
    for name in ("sacd", "nbc", "lqr"):
        p50, p99, worst = (float(rows[name][c]) for c in ("controller_doStep_p50_us", "controller_doStep_p99_us", "controller_doStep_max_us"))
        assert 0 < p50 <= p99 <= worst
    assert float(rows["nbc"]["controller_doStep_p50_us"]) > float(rows["lqr"]["controller_doStep_p50_us"])  # 243 rules against a matrix
    assert rows["CrashingController"]["controller_doStep_p50_us"] == "nan"  # it died: no timing came back
    table = (out / "comparison.md").read_text()
    assert "controller step p50 / p99 / max [µs]" in table
