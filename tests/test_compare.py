"""hfv-cosim compare: controllers side by side, each in its own process; failures are rows, not aborts."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
import zipfile

import pytest

from cosim.cli import main

from .conftest import assert_no_fatal_output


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
    assert "| paper: NBC | published |  | -1 .. 0.4 | -6 .. 10 |" in md
    assert "| paper: SACD | published |  | -1 .. 0.35 | -2 .. 3 |" in md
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
    assert float(rows["CrashingController"]["controller_doStep_p50_us"]) > 0  # it died: its steps to then are timed
    table = (out / "comparison.md").read_text()
    assert "controller step p50 / p99 / max [µs]" in table


def compare_cli(cwd, env, *args: str) -> subprocess.CompletedProcess:
    """hfv-cosim compare in a process of its own, as a user or a CI job runs it."""
    return subprocess.run([sys.executable, "-m", "cosim.cli", "compare", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_a_row_that_ended_early_says_what_simulated_time_its_metrics_cover(comparison):
    _, out, rows = comparison
    assert float(rows["lqr"]["metrics_to"]) == 2.0
    assert float(rows["CrashingController"]["metrics_to"]) == 0.5  # the rows it left, to where it died
    assert float(rows["DiscardingController"]["metrics_to"]) == 0.5
    table = {line.split(" | ")[0]: line.split(" | ") for line in (out / "comparison.md").read_text().splitlines()}
    assert "metrics over [s]" in table["| controller"]
    assert table["| lqr"][2] == "0 .. 2"
    assert table["| CrashingController"][2] == "0 .. 0.5 of 2"
    assert table["| DiscardingController"][2] == "0 .. 0.5 of 2"


def test_a_long_status_is_cut_at_a_word_with_an_ellipsis_and_comparison_csv_has_all_of_it(comparison):
    _, out, rows = comparison
    line = next(x for x in (out / "comparison.md").read_text().splitlines() if x.startswith("| CrashingController |"))
    cell = line.split(" | ")[1]
    whole = f"crashed: {rows['CrashingController']['reason']}"
    assert len(whole) > 120 and "(Python: hfv_test_crashing_controller.py:" in whole  # comparison.csv: every word
    assert cell.endswith(" …") and len(cell) <= 120
    kept = cell.removesuffix(" …")
    assert whole.startswith(kept) and whole[len(kept)] == " "  # ends where a word ends
    assert kept.count("(") == kept.count(")")  # and leaves no parenthesis open on a word or two


def test_cells_without_a_value_read_a_dash_never_none(comparison):
    _, out, _ = comparison
    md = (out / "comparison.md").read_text()
    assert "None" not in md
    cells = next(x for x in md.splitlines() if x.startswith("| CrashingController |")).strip("| ").split(" | ")
    assert cells[-2] == "-" and cells[-1] != "-"  # it died: no µs/step, but the timing of its steps to then


def test_a_compare_whose_runs_left_no_data_tables_dashes_and_prints_no_matplotlib_warning(scratch, test_fmu):
    cwd, env = scratch
    proc = compare_cli(cwd, env, "--controllers", str(test_fmu("hfv_test_abort_init_controller")), "--stop-time",
                       "1", "--out", "cmp")
    assert proc.returncode == 1
    assert_no_fatal_output(proc.stdout + proc.stderr)
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hfv-cosim: AbortInitController: crashed: controller in "
                                               "fmi2Instantiate, before the first step"), proc.stderr
    md = (cwd / "cmp" / "comparison.md").read_text()
    row = next(x for x in md.splitlines() if x.startswith("| AbortInitController |")).strip("| ").split(" | ")
    assert row[2:] == ["-"] * (len(row) - 2)  # died before its first step: no value at all, and no 'None .. None'
    assert (cwd / "cmp" / "error_h.png").read_bytes()[:4] == b"\x89PNG"


def _bad_controller(kind: str, cwd, test_fmu, plant_fmu):
    """A controller path of each kind `run` refuses, made in cwd (or the misbehaving FMU without delta_e)."""
    if kind == "missing":
        return cwd / "missing.fmu"
    if kind == "directory":  # an unpacked FMU, say
        (cwd / "unpacked.fmu").mkdir()
        return cwd / "unpacked.fmu"
    if kind == "not a zip":
        (cwd / "notzip.fmu").write_text("not a zip archive")
        return cwd / "notzip.fmu"
    if kind == "model exchange only":  # the plant with its CoSimulation element taken out
        with zipfile.ZipFile(plant_fmu) as src, zipfile.ZipFile(cwd / "meonly.fmu", "w") as out:
            for item in src.infolist():
                data = src.read(item)
                if item.filename == "modelDescription.xml":
                    data = re.sub(rb"<CoSimulation.*?</CoSimulation>\s*", b"", data, flags=re.S)
                out.writestr(item, data)
        return cwd / "meonly.fmu"
    return test_fmu("hfv_test_half_controller")  # no delta_e output: it breaks the controller contract


@pytest.mark.parametrize("kind, says", [
    ("missing", "no controller"), ("directory", "directory"), ("not a zip", "not a zip archive"),
    ("model exchange only", "co-simulation"), ("breaks the contract", "delta_e"),
])
def test_a_controller_that_run_would_refuse_stops_the_compare_before_any_run(scratch, test_fmu, plant_fmu, kind,
                                                                              says):
    cwd, env = scratch
    bad = _bad_controller(kind, cwd, test_fmu, plant_fmu)
    proc = compare_cli(cwd, env, "--controllers", f"lqr,{bad}", "--stop-time", "1", "--out", "cmp")
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hfv-cosim: error: ") and err[0].count("hfv-cosim:") == 1, proc.stderr
    assert bad.name in err[0] and says in err[0], err[0]
    assert proc.stdout == "" and not (cwd / "cmp" / "runs").exists()  # lqr did not run either
