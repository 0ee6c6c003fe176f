"""Runs that end early end cleanly: Discard, a destabilizing frame, Ctrl-C; files are never half written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.cli import main
from cosim.engine.master import Component, Master, System
from cosim.reporting.results import CsvStream
from cosim.reporting.results import write_csv
from cosim.jobs.run import run_scenario


def plant_alone(plant_fmu, **parameters) -> Master:
    return Master(System(components=[Component("plant", plant_fmu, parameters)], connections=[],
                         record=["plant.V", "plant.h", "plant.alpha"], source="test system"))


def test_plant_leaving_its_envelope_gives_partial_results_and_a_reason(any_plant_fmu):
    # The open-loop short period is unstable: an elevator 5 deg off trim drives alpha out of the envelope.
    result = plant_alone(any_plant_fmu, delta_e=0.3).run(60.0, 0.01, record_every=1)
    assert result.status == "discard"
    assert result.reason.startswith("plant discarded the step from t=")
    assert "terminated" in result.reason
    assert 0.0 < result.end_time < 60.0
    assert result.steps == round(result.end_time / 0.01)
    assert len(result.time) == result.steps + 1 and result.time[-1] == pytest.approx(result.end_time)
    assert np.all(np.isfinite(result.values))


def test_a_frame_too_long_for_the_loop_is_a_failed_run_not_a_crash(cli_env, capsys):
    code = main(["run", "--controller", "lqr", "--step", "0.2", "--stop-time", "60", "--out", "long-frame",
                 "--no-figures"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hfv-cosim: the run ended with a Discard at t = ")
    metrics = json.loads((cli_env / "long-frame" / "metrics.json").read_text())
    assert metrics["status"] == "discard" and "plant discarded" in metrics["reason"]
    assert 0 < metrics["sim_time"] < 60
    # The same loop at 0.1 s still holds (measured: stable up to 0.1 s, diverges at 0.2 s).
    assert main(["run", "--controller", "lqr", "--step", "0.1", "--stop-time", "60", "--out", "ok-frame",
                 "--no-figures"]) == 0


def test_ctrl_c_keeps_the_results_so_far(build_dir, tmp_path):
    calls = []

    def interrupt(done, total):
        calls.append(done)
        if len(calls) == 3:
            raise KeyboardInterrupt

    out = run_scenario("nominal", tmp_path, controller="lqr", build_dir=build_dir, figures=False,
                       progress=interrupt)
    assert out.metrics["status"] == "interrupted"
    # The run stops at the first communication point after the interrupt reached it (the parent reads the child's
    # time every 10 ms: some simulated seconds later at most); every step done is kept.
    assert calls[-1] <= out.result.end_time < calls[-1] + 5.0
    saved = np.loadtxt(tmp_path / "result.csv", delimiter=",", skiprows=1)
    assert saved[-1, 0] == pytest.approx(out.result.end_time)
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "interrupted"


def test_a_failed_write_leaves_the_previous_file_whole(plant_fmu, tmp_path, monkeypatch):
    result = plant_alone(plant_fmu).run(0.1, 0.01)
    path = write_csv(tmp_path / "result.csv", result)
    before = path.read_bytes()

    def broken(self, times, values):
        self._f.write("0.0,1")
        raise OSError("disk full")

    monkeypatch.setattr(CsvStream, "write", broken)
    with pytest.raises(OSError):
        write_csv(path, result)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["result.csv"]
