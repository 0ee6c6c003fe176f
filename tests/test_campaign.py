"""Robustness campaigns on Dask: a small campaign, determinism, failures of every kind, resume, bad input."""

from __future__ import annotations

import csv
import json
import os
import signal

import pytest

from cosim.jobs.campaign import run_campaign
from cosim.cli import main
from cosim.engine.master import ConfigError

from .conftest import start_loopback_cluster

SMALL = """
per_run_seed = "plant.noise_seed"
[parameter."plant.C[LDM]_*"]
relative = 0.02
[parameter."plant.m"]
relative = 0.05
[parameter."plant.sigma_h_meas"]
choice = [0.0, 0.1]
[scheme]
choice = ["gauss-seidel", "jacobi"]
"""


@pytest.fixture
def spec(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def rows_of(out):
    return list(csv.DictReader((out / "runs.csv").open()))


def comparable(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_time",)} for r in rows]


def test_a_small_campaign_on_a_local_cluster(build_dir, spec, tmp_path):
    out = tmp_path / "c"
    seen = []
    summary = run_campaign("nominal", "lqr", 6, str(spec), out, seed=5, workers=2, stop_time=2.0,
                           build_dir=str(build_dir), progress=lambda d, t, note: seen.append((d, t, note)))
    rows = rows_of(out)
    assert [int(r["index"]) for r in rows] == list(range(6))
    assert all(r["status"] == "ok" for r in rows) and summary["runs"] == 6
    assert {r["scheme"] for r in rows} <= {"gauss-seidel", "jacobi"}
    assert len({r["plant.m"] for r in rows}) == 6 and len({r["plant.noise_seed"] for r in rows}) == 6
    assert seen[-1][:2] == (6, 6) and seen[-1][2].startswith("success ")
    assert 0.0 <= summary["success_rate"] <= 1.0 and "max_abs_h_percentiles" in summary
    for name in ("summary.md", "summary.json", "hist_errors.png", "runs.jsonl", "campaign.json"):
        assert (out / name).exists(), name


def test_same_seed_same_table_other_seed_other_draws(build_dir, spec, tmp_path):
    a, b, c = (tmp_path / n for n in "abc")
    run_campaign("nominal", "lqr", 3, str(spec), a, seed=11, workers=1, stop_time=1.0, build_dir=str(build_dir))
    run_campaign("nominal", "lqr", 3, str(spec), b, seed=11, workers=2, stop_time=1.0, build_dir=str(build_dir))
    run_campaign("nominal", "lqr", 3, str(spec), c, seed=12, workers=1, stop_time=1.0, build_dir=str(build_dir))
    assert comparable(rows_of(a)) == comparable(rows_of(b))
    assert [r["plant.m"] for r in rows_of(a)] != [r["plant.m"] for r in rows_of(c)]


def test_resume_after_an_interruption_runs_only_what_is_missing(build_dir, spec, tmp_path):
    out = tmp_path / "r"

    def stop_after_two(done, total, note):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign("nominal", "lqr", 5, str(spec), out, seed=3, workers=1, stop_time=1.0,
                     build_dir=str(build_dir), progress=stop_after_two)
    first = [json.loads(line)["index"] for line in (out / "runs.jsonl").read_text().splitlines()]
    assert len(first) == 2
    summary = run_campaign("nominal", "lqr", 5, str(spec), out, seed=3, workers=1, stop_time=1.0,
                           build_dir=str(build_dir))
    indices = [json.loads(line)["index"] for line in (out / "runs.jsonl").read_text().splitlines()]
    assert sorted(indices) == list(range(5)) and indices[:2] == first  # nothing ran twice
    assert summary["new_runs"] == 3
    fresh = tmp_path / "fresh"
    run_campaign("nominal", "lqr", 5, str(spec), fresh, seed=3, workers=1, stop_time=1.0, build_dir=str(build_dir))
    assert comparable(rows_of(out)) == comparable(rows_of(fresh))


def test_another_campaign_in_the_same_directory_is_refused(build_dir, spec, tmp_path):
    out = tmp_path / "x"
    run_campaign("nominal", "lqr", 1, str(spec), out, seed=1, workers=1, stop_time=0.5, build_dir=str(build_dir))
    with pytest.raises(ConfigError, match="holds another campaign"):
        run_campaign("nominal", "lqr", 1, str(spec), out, seed=2, workers=1, stop_time=0.5, build_dir=str(build_dir))


def test_crashing_and_hanging_fmus_are_failed_runs_and_the_campaign_finishes(build_dir, spec, tmp_path, test_fmu):
    crash = run_campaign("nominal", str(test_fmu("hfv_test_crashing_controller")), 3, str(spec), tmp_path / "crash",
                         workers=2, stop_time=1.0, build_dir=str(build_dir))
    rows = rows_of(tmp_path / "crash")
    assert len(rows) == 3 and all(r["status"] == "crashed" and "signal 6" in r["reason"] for r in rows)
    assert crash["success_rate"] == 0.0
    run_campaign("nominal", str(test_fmu("hfv_test_hanging_controller")), 2, str(spec), tmp_path / "hang",
                 workers=2, stop_time=1.0, timeout=8.0, build_dir=str(build_dir))
    rows = rows_of(tmp_path / "hang")
    assert len(rows) == 2 and all(r["status"] == "timeout" for r in rows)


@pytest.fixture
def loopback_cluster(tmp_path):
    """A Dask scheduler and two workers of this test's own (it kills one)."""
    address, procs = start_loopback_cluster(tmp_path)
    yield address, procs[1:]
    for p in procs:
        p.kill()
        p.wait()


def test_a_worker_killed_mid_campaign_does_not_lose_runs(build_dir, spec, tmp_path, loopback_cluster):
    address, workers = loopback_cluster
    killed = []

    def kill_one(done, total, note):
        if done == 1 and not killed:
            os.kill(workers[0].pid, signal.SIGKILL)
            killed.append(workers[0].pid)

    summary = run_campaign("nominal", "lqr", 6, str(spec), tmp_path / "k", scheduler=address, stop_time=3.0,
                           build_dir=str(build_dir), progress=kill_one)
    rows = rows_of(tmp_path / "k")
    assert killed and [int(r["index"]) for r in rows] == list(range(6))
    # Runs on the killed worker were rescheduled on the other one (or, had it died too, marked worker-lost).
    assert all(r["status"] in ("ok", "worker-lost") for r in rows)
    assert summary["statuses"].get("ok", 0) >= 5


@pytest.mark.parametrize("text, message", [
    ("[parameter.\"plant.CL_a\"]\nrelativ = 0.1\n", "unknown key 'relativ'"),
    ("[parameter.\"plant.nothing*\"]\nrelative = 0.1\n", "matches no parameter of 'plant'"),
    ("[parameter.\"engine.CL_a\"]\nrelative = 0.1\n", "the system has no FMU 'engine'"),
    ("[parameter.\"plant.CL_a\"]\nrelative = 1.5\n", "relative must be a number in [0, 1)"),
    ("[parameter.\"plant.CL_a\"]\nuniform = [2, 1]\n", "uniform needs low <= high"),
    ("[scheme]\nchoice = [\"euler\"]\n", "scheme must be choice"),
    ("[parameter.\"plant.CL_a\"\nrelative = 0.1\n", "not valid TOML"),
])
def test_a_bad_uncertainty_file_is_one_clear_error(cli_env, capsys, text, message):
    bad = cli_env / "bad.toml"
    bad.write_text(text)
    assert main(["campaign", "--controller", "lqr", "--samples", "1", "--uncertainty", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and message in err[0]
