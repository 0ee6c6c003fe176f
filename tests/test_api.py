"""The Python API (cosim/api.py): the command line's jobs as functions, with its checks and its messages."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

import cosim
from cosim.cli import main

from .conftest import ROOT


def test_the_example_of_docs_master_md_runs(cli_env, tmp_path):
    """The documented example, as a user pastes it: a fresh interpreter, the build folder of the environment."""
    text = (ROOT / "docs" / "master.md").read_text()
    section = text.split("## The Python API", 1)[1]
    (code,) = re.findall(r"```python\n(.*?)```", section.split("\n## ", 1)[0], re.S)
    script = tmp_path / "example.py"
    script.write_text(code)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=cli_env, timeout=300,
                          env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("ok 1001 max |V~| = ")
    assert lines[1].startswith("[('lqr', 'ok', ") and "('sacd', 'ok', " in lines[1]
    assert lines[2] == "step: must be > 0, got 0"


def test_simulate_gives_every_recorded_row_as_a_structured_array_and_the_metrics(cli_env):
    sim = cosim.simulate(scenario="small-step", controller="lqr", stop_time=2, record_every=1,
                         parameters={"reference.V_step1_value": 7705.0})
    assert sim.status == "ok" and sim.reason == "" and sim.files == []
    assert sim.names[0] == "time" and "plant.V" in sim.names and len(sim.result) == 2001
    assert sim.result["time"][-1] == 2.0
    assert sim.metrics["parameters"]["reference"]["V_step1_value"] == 7705.0
    e = sim["plant.V"] - sim["reference.V_ref"]
    assert e.max() == sim.metrics["V_err_max"] and e.min() == sim.metrics["V_err_min"]


def test_simulate_writes_its_files_where_asked(cli_env):
    sim = cosim.simulate(scenario="small-step", controller="lqr", stop_time=1, out_dir=cli_env / "here",
                         figures=True)
    assert (cli_env / "here" / "result.csv").exists() and (cli_env / "here" / "tracking_V.png").exists()
    assert set(sim.files) >= {cli_env / "here" / "result.csv", cli_env / "here" / "metrics.json"}


@pytest.mark.parametrize("kwargs, cli, message", [
    ({"step": 0}, ["--step", "0"], "step: must be > 0, got 0"),
    ({"stop_time": float("nan")}, ["--stop-time", "nan"], "stop_time: nan is not a finite number"),
    ({"record_every": 0}, ["--record-every", "0"], "record_every: must be >= 1, got 0"),
    ({"timeout": -1}, ["--timeout", "-1"], "timeout: must be > 0, got -1"),
    ({"max_memory_mb": 10}, ["--max-memory", "10"], "max_memory_mb: must be >= 64, got 10"),
    ({"scheme": "euler"}, ["--scheme", "euler"], "scheme: must be gauss-seidel or jacobi, got 'euler'"),
    ({"parameters": {"nodot": 1}}, ["--set", "nodot=1"], "parameters: expected 'FMU.VARIABLE', got 'nodot'"),
    ({"realtime": 0}, ["--realtime", "0"], "realtime: must be > 0, got 0"),
    ({"realtime": 5000}, ["--realtime", "5000"], "realtime: must be <= 1000, got 5000"),
])
def test_a_bad_argument_is_the_command_lines_one_line_error_before_anything_runs(cli_env, capsys, kwargs, cli,
                                                                                   message):
    with pytest.raises(cosim.InputError) as caught:
        cosim.simulate(scenario="small-step", controller="lqr", **kwargs)
    assert str(caught.value) == message and "\n" not in message
    assert main(["run", "--scenario", "small-step", "--controller", "lqr", *cli]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hfv-cosim: error: ") and "\n" not in err
    assert not list(cli_env.rglob("result.csv*"))


@pytest.mark.parametrize("kwargs", [{"controller": "nope"}, {"scenario": "no-such-scenario"},
                                    {"parameters": {"plant.no_such": 1.0}}])
def test_bad_input_deeper_down_raises_the_command_lines_very_message(cli_env, capsys, kwargs):
    with pytest.raises(cosim.InputError.__mro__[1]) as caught:  # ConfigError
        cosim.simulate(**kwargs)
    cli = {"controller": ["--controller", "nope"], "scenario": ["--scenario", "no-such-scenario"],
           "parameters": ["--set", "plant.no_such=1.0"]}[next(iter(kwargs))]
    assert main(["run", *cli]) == 2
    err = capsys.readouterr().err.strip()
    assert err.removeprefix("hfv-cosim: error: ").replace("--set", "parameters") == str(caught.value)


def test_a_run_whose_controller_crashes_is_a_status_not_an_exception(cli_env, test_fmu):
    sim = cosim.simulate(controller=str(test_fmu("hfv_test_segv_controller")), stop_time=1)
    assert sim.status == "crashed" and "controller in fmi2DoStep from t = 0.2 s" in sim.reason
    assert sim.metrics["fault"]["signal_name"] == "SIGSEGV" and sim.result["time"][-1] == pytest.approx(0.2)


def test_compare_gives_the_table_rows(cli_env):
    rows = cosim.compare(scenario="small-step", controllers="lqr,sacd", stop_time=2, jobs=2)
    assert [r["controller"] for r in rows] == ["lqr", "sacd"] and all(r["status"] == "ok" for r in rows)
    assert all(np.isfinite(r["iae_V"]) for r in rows)


def test_in_a_process_with_threads_simulate_runs_in_a_fresh_interpreter_with_the_same_result(cli_env):
    """A notebook kernel has threads: no fork there; the run is the command line's, its files read back."""
    import threading

    forked = cosim.simulate(scenario="small-step", controller="lqr", stop_time=1, record_every=1)
    stop = threading.Event()
    waiting = threading.Thread(target=stop.wait, daemon=True)
    waiting.start()
    try:
        assert threading.active_count() > 1
        fresh = cosim.simulate(scenario="small-step", controller="lqr", stop_time=1, record_every=1)
        with pytest.raises(cosim.InputError.__mro__[1]) as caught:  # ConfigError, the command line's message
            cosim.simulate(scenario="small-step", controller="lqr", parameters={"plant.no_such": 1.0})
    finally:
        stop.set()
        waiting.join()
    assert fresh.status == "ok" and fresh.names == forked.names
    assert all(np.array_equal(fresh[n], forked[n]) for n in forked.names)
    assert fresh.metrics["V_err_max"] == forked.metrics["V_err_max"]
    assert "parameters: parameters of 'plant': FMU 'plant' (HfvPlant.fmu) has no variable 'no_such'" in str(caught.value)
