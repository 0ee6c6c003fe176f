"""Robustness campaigns on Dask: a small campaign, determinism, failures of every kind, resume, bad input."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import subprocess
import sys
import tempfile
import time

import pytest

from cosim.jobs.campaign import (CACHE_GRACE, CACHE_LOCK, CACHE_MAX_AGE, FMU_CACHE, materialize, run_campaign,
                                 sweep_fmu_cache)
from cosim.cli import main
from cosim.engine.master import ConfigError

from .conftest import assert_no_fatal_output, start_loopback_cluster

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


HOUR = 3600.0


def _cached(cache, name: str, size: int, age: float):
    """A file of `size` bytes in the FMU cache, last used `age` seconds ago."""
    path = cache / name
    path.write_bytes(b"x" * size)
    used = time.time() - age
    os.utime(path, (used, used))
    return path


@pytest.fixture
def fmu_cache(tmp_path, monkeypatch):
    """The workers' FMU cache in a temporary directory of this test's own."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    cache = tmp_path / FMU_CACHE
    cache.mkdir()
    return cache


def test_the_fmu_cache_drops_what_no_run_used_for_a_day_and_keeps_the_rest(fmu_cache):
    stale = _cached(fmu_cache, f"{'a' * 64}.fmu", 1000, CACHE_MAX_AGE + HOUR)
    orphan = _cached(fmu_cache, f"{'b' * 64}.4242.part", 1000, CACHE_MAX_AGE + HOUR)  # its writer was killed
    recent = _cached(fmu_cache, f"{'c' * 64}.fmu", 1000, HOUR)
    path = materialize("d" * 64, b"a new FMU")
    assert path == fmu_cache / f"{'d' * 64}.fmu" and path.read_bytes() == b"a new FMU"
    assert not stale.exists() and not orphan.exists() and recent.exists()


def test_a_cached_fmu_that_a_run_uses_is_marked_used_and_kept(fmu_cache):
    sha = "e" * 64
    old = _cached(fmu_cache, f"{sha}.fmu", 1000, CACHE_MAX_AGE + HOUR)
    inode = old.stat().st_ino
    assert materialize(sha, b"x" * 1000) == old
    assert old.stat().st_ino == inode and time.time() - old.stat().st_mtime < 60  # not written again: marked
    materialize("f" * 64, b"another FMU")  # the sweep of the next use keeps it
    assert old.exists()


def test_the_fmu_cache_is_kept_under_its_size_bound_least_recently_used_first(fmu_cache):
    files = [_cached(fmu_cache, f"{i}.fmu", 1000, (i + 1) * HOUR) for i in range(5)]  # 0 the most recently used
    removed = sweep_fmu_cache(fmu_cache, max_bytes=2500)
    assert sorted(removed) == sorted(files[2:])
    assert [f.exists() for f in files] == [True, True, False, False, False]


def test_a_sweep_never_removes_an_fmu_used_within_its_grace_period_whatever_the_size(fmu_cache):
    fresh = _cached(fmu_cache, "fresh.fmu", 5000, CACHE_GRACE / 2)  # a run may be about to open it
    older = _cached(fmu_cache, "older.fmu", 1000, 2 * CACHE_GRACE)
    assert sweep_fmu_cache(fmu_cache, max_bytes=1000) == [older]
    assert fresh.exists()


def test_a_sweep_leaves_the_cache_alone_while_another_worker_uses_it(fmu_cache):
    stale = _cached(fmu_cache, f"{'a' * 64}.fmu", 1000, CACHE_MAX_AGE + HOUR)
    holder = subprocess.Popen([sys.executable, "-c", "import fcntl, sys, time\n"
                               "lock = open(sys.argv[1], 'a')\nfcntl.flock(lock, fcntl.LOCK_SH)\n"
                               "print('using', flush=True)\ntime.sleep(120)\n", str(fmu_cache / CACHE_LOCK)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "using\n"
        assert sweep_fmu_cache(fmu_cache) == [] and stale.exists()
    finally:
        holder.kill()
        holder.wait()
    assert sweep_fmu_cache(fmu_cache) == [stale] and not stale.exists()


def campaign_cli(cwd, env, *args: str) -> subprocess.CompletedProcess:
    """hfv-cosim campaign in a process of its own, as a user or a CI job runs it."""
    return subprocess.run([sys.executable, "-m", "cosim.cli", "campaign", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("module, ended", [
    ("hfv_test_crashing_controller", "died (crashed 2)"),
    ("hfv_test_nan_controller", "ended in error"),
    ("hfv_test_discarding_controller", "ended in discard"),
])
def test_a_campaign_in_which_no_run_completes_exits_1_with_one_line_and_says_so(scratch, spec, test_fmu, module,
                                                                                 ended):
    cwd, env = scratch
    proc = campaign_cli(cwd, env, "--controller", str(test_fmu(module)), "--samples", "2", "--uncertainty",
                        str(spec), "--stop-time", "1", "--workers", "1", "--out", "camp")
    assert proc.returncode == 1
    assert_no_fatal_output(proc.stdout + proc.stderr)
    assert proc.stderr.strip().splitlines() == [f"hfv-cosim: campaign: no run completed: 2 of 2 runs {ended}; "
                                                "runs.csv says where"]
    assert proc.stdout.strip().splitlines()[-1] == ("wrote camp/runs.csv, runs.jsonl, summary.md and summary.json "
                                                    "(0/2 successful)")  # no figures: none is named
    md = (cwd / "camp" / "summary.md").read_text()
    assert "No run completed (ended ok)" in md and "Figures:" not in md and "Worst completed runs" not in md
    assert md.count("\n- run ") == 2  # how each run ended: the one section with something in it
    assert json.loads((cwd / "camp" / "summary.json").read_text())["figures"] == []
    assert not list((cwd / "camp").glob("*.png"))
    rows = rows_of(cwd / "camp")  # the rows a resume reads, as ever
    assert len(rows) == 2 and all(r["status"] != "ok" and r["success"] == "False" for r in rows), rows


def test_runs_that_end_in_error_are_counted_on_stderr_and_the_figures_named_are_the_ones_written(scratch, tmp_path):
    cwd, env = scratch
    masses = tmp_path / "masses.toml"
    masses.write_text('[parameter."plant.m"]\nchoice = [300.0, -300.0]\n')  # the plant refuses a negative mass
    proc = campaign_cli(cwd, env, "--controller", "lqr", "--samples", "4", "--seed", "1", "--uncertainty",
                        str(masses), "--stop-time", "0.5", "--workers", "1", "--out", "camp")
    assert proc.returncode == 0, proc.stderr  # some runs completed
    statuses = [r["status"] for r in rows_of(cwd / "camp")]
    errors = statuses.count("error")
    assert 0 < errors < 4 and statuses.count("ok") == 4 - errors, statuses  # seed 1 draws both masses
    assert proc.stderr.strip().splitlines() == [f"hfv-cosim: campaign: {errors} of 4 runs ended in error; "
                                                "runs.csv says where"]
    summary = json.loads((cwd / "camp" / "summary.json").read_text())
    figures = summary["figures"]
    assert "hist_errors.png" in figures and all((cwd / "camp" / f).stat().st_size > 0 for f in figures)
    assert sorted(figures) == sorted(p.name for p in (cwd / "camp").glob("*.png"))
    files = ["runs.csv", "runs.jsonl", "summary.md", "summary.json", *figures]
    assert proc.stdout.strip().splitlines()[-1] == (f"wrote camp/{', '.join(files[:-1])} and {files[-1]} "
                                                    f"({summary['successes']}/4 successful)")
    md = (cwd / "camp" / "summary.md").read_text()
    assert "Figures: " + ", ".join(f"`{f}`" for f in figures) in md and "No run completed" not in md
