"""A run too big to be meant (more than 1e8 communication steps, or a result.csv of more than 1 GB) is refused
before anything runs: exit 2, one line with the projected steps and size and how to go ahead (`--force`).

The projection against real runs of the real FMUs (its steps, rows and bytes are what a run makes), the rules
for any numbers (hypothesis), and every command that runs a scenario through the real command line.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.engine.errors import ConfigError
from cosim.jobs import run_size
from cosim.jobs.run import prepare, run_scenario
from .cli_cases import run_each_in_a_folder
from .conftest import assert_no_fatal_output

FORCE = "give --force to run it anyway"


# -- the projection is what a run makes -------------------------------------------------------------------------

# The second: a shorter last step, and a stop time that is not an n-th point (recorded all the same).
@pytest.mark.parametrize("stop_time, every", [(2.0, 1), (0.7055, 3)])
def test_the_projection_is_the_steps_rows_and_bytes_of_a_real_run(build_dir, tmp_path, stop_time, every):
    prepared = prepare("nominal", controller="lqr", stop_time=stop_time, record_every=every, build_dir=build_dir)
    projection = run_size.check_scenario(*prepared)
    out = run_scenario(prepared[0], tmp_path, figures=False, prepared=prepared)
    assert out.metrics["status"] == "ok"
    csv = tmp_path / "result.csv"
    lines = csv.read_text().splitlines()
    assert projection.steps == out.metrics["steps"] == out.result.steps
    assert projection.rows == len(lines) - 1
    assert projection.columns + 1 == len(lines[0].split(","))
    body = csv.stat().st_size - len(lines[0]) - 1
    assert body == pytest.approx(projection.csv_bytes, rel=0.1), (body, projection.csv_bytes)


# -- the rules, for any numbers ----------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e3, max_value=1e3), st.floats(min_value=1e-6, max_value=1e4),
       st.floats(min_value=1e-7, max_value=10.0))
def test_the_steps_are_whole_steps_and_one_shorter_last_step_that_lands_on_the_stop_time(start, span, step):
    stop = start + span
    if not stop - start >= step * (1 - 1e-9):
        return  # shorter than one step: the master refuses it
    n = run_size.communication_steps(start, stop, step)
    span = stop - start
    assert (n - 1) * step < span * (1 + 1e-12)  # no step starts at or after the stop time
    assert n * step >= span - 2e-9 * step - 1e-12 * span  # ... and the last one reaches it


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=1, max_value=5000), st.integers(min_value=1, max_value=600))
def test_the_rows_are_the_start_every_nth_point_and_the_stop_time(steps, every):
    recorded = [0] + [k + 1 for k in range(steps) if (k + 1) % every == 0]
    if steps % every:
        recorded.append(steps)  # the master records the stop time when it is not an n-th point
    assert run_size.recorded_rows(steps, every) == len(recorded)


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=1, max_value=10 ** 13), st.integers(min_value=0, max_value=10 ** 11),
       st.integers(min_value=1, max_value=500), st.booleans())
def test_a_run_is_refused_exactly_when_it_passes_a_limit_and_never_when_forced(steps, rows, columns, force):
    too_big = steps > run_size.MAX_STEPS or run_size.csv_bytes(rows, columns) > run_size.MAX_CSV_BYTES and rows > 0
    run_size.check(steps, rows, columns, force=True)  # forced: whatever the size
    try:
        run_size.check(steps, rows, columns, force=force, cause="--step 1e-09")
    except ConfigError as exc:
        line = str(exc)
        assert too_big and not force
        assert "\n" not in line and line.startswith("--step 1e-09: the run would make ")
        assert f"{steps:,} communication steps" in line and line.endswith(FORCE + " (force=True in Python)")
        assert ("more than 100,000,000)" in line) == (steps > run_size.MAX_STEPS)
        assert ("of result.csv" in line) == (rows > 0)
    else:
        assert not too_big or force


def test_a_step_too_small_for_its_steps_to_be_counted_is_refused_in_one_line():
    with pytest.raises(ConfigError, match="more communication steps than can be counted"):
        run_size.communication_steps(0.0, 200.0, 1e-310)


# -- every command that runs a scenario -------------------------------------------------------------------------

HUGE = 'stop_time = 200000.0'  # 2e8 steps at the scenario's 1 ms


def _huge_scenario(d: Path) -> str:
    nominal = (d / "scenarios" / "nominal.toml").read_text()
    assert "stop_time = 200.0" in nominal
    (d / "scenarios" / "huge.toml").write_text(nominal.replace("stop_time = 200.0", HUGE))
    return "scenarios/huge.toml"


CASES = [  # (name, arguments, what the one line must hold)
    ("run-step", lambda d: ["run", "--controller", "lqr", "--step", "1e-9"],
     ["--step 1e-09: the run would make 200,000,000,000 communication steps (200 s in steps of 1e-09 s; more than "
      "100,000,000) and write about ", " TB of result.csv (20,000,000,001 rows of 20 columns, one every 10 steps; "
      "more than 1 GB)"]),
    ("run-size-only", lambda d: ["run", "--controller", "lqr", "--stop-time", "40000", "--record-every", "1"],
     ["--stop-time 40000, --record-every 1: the run would make 40,000,000 communication steps (40000 s in steps "
      "of 0.001 s) and write about 15.8 GB of result.csv (40,000,001 rows of 20 columns, one every step; more "
      "than 1 GB)"]),
    ("run-scenario-file", lambda d: ["run", "--controller", "lqr", "--scenario", _huge_scenario(d)],
     ["scenarios/huge.toml: the run would make 200,000,000 communication steps"]),
    ("gate", lambda d: ["gate", "--controller", "lqr", "--max-V-err", "1", "--step", "1e-9"],
     ["--step 1e-09: the run would make 200,000,000,000 communication steps"]),
    ("compare", lambda d: ["compare", "--controllers", "lqr,nbc", "--step", "1e-9"],
     ["controller lqr: --step 1e-09: the run would make 200,000,000,000 communication steps",
      "rows of 20 columns"]),
    ("campaign", lambda d: ["campaign", "--controller", "lqr", "--samples", "2", "--stop-time", "2e5"],
     ["--stop-time 200000: each campaign run would make 200,000,000 communication steps (200000 s in steps of "
      "0.001 s; more than 100,000,000); "]),
    ("campaign-dry-run", lambda d: ["campaign", "--controller", "lqr", "--samples", "2", "--stop-time", "2e5",
                                    "--dry-run"], ["each campaign run would make 200,000,000 communication steps"]),
    ("margins", lambda d: ["margins", "--controller", "lqr", "--step", "1e-9"],
     ["--step 1e-09: each margin trial would make 200,000,000,000 communication steps (200 s in steps of 1e-09 s; "
      "more than 100,000,000); "]),
]


def test_every_command_refuses_a_run_too_big_to_be_meant_in_one_line_before_anything_runs(scratch, tmp_path):
    cwd, env = scratch
    temp = tmp_path / "tmp"
    temp.mkdir()
    env = dict(env, TMPDIR=str(temp))

    results = run_each_in_a_folder(cwd, env, CASES, lambda setup, d: setup(d))
    wrong = []
    for name, _, expected, proc, seconds, d in results:
        lines = proc.stderr.strip().splitlines()
        assert_no_fatal_output(proc.stderr + proc.stdout)
        if not (proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("hfv-cosim: error: ")
                and lines[0].endswith(f"; {FORCE} (force=True in Python)") and all(e in lines[0] for e in expected)):
            wrong.append(f"{name}: exit {proc.returncode}: {proc.stderr.strip()[-700:]}")
        assert seconds < 20, f"{name} took {seconds:.1f} s"
        written = [p for p in d.rglob("*") if p.name.startswith(("result.csv", "metrics.json", "runs.", "summary.",
                                                                 "campaign.json", "margins."))]
        assert not written, f"{name}: {written}"
    assert not wrong, "\n".join(wrong)
    assert list(temp.iterdir()) == []  # no supervision folder: no simulation process was started


def test_force_goes_ahead_with_a_run_the_guard_refuses(scratch):
    cwd, env = scratch
    args = [sys.executable, "-m", "cosim.cli", "run", "--controller", "lqr", "--step", "1e-9", "--stop-time", "0.2",
            "--out", "out", "--no-figures", "--timeout", "3"]
    refused = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "would make 200,000,000 communication steps" in refused.stderr
    forced = subprocess.run([*args, "--force"], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert forced.returncode == 1, forced.stderr  # it ran, until its time limit stopped it
    m = json.loads((cwd / "out" / "metrics.json").read_text())
    assert m["status"] == "timeout" and m["steps"] > 0
