"""The master runs the closed loop: LQR on the nominal scenario at 1 ms, both schemes; result files."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from controller.contract import CONTRACT_INPUTS, CONTRACT_OUTPUTS
from cosim.jobs.run import run_scenario
from cosim.config.scenario import load_scenario

REQUIRED_METRICS = ("status", "V_err_min", "V_err_max", "h_err_min", "h_err_max", "iae_V", "iae_h", "rms_V",
                    "rms_h", "steps", "sim_time", "wall_time", "real_time_factor")

# Measured at 1 ms (record every 10 ms), see docs/master.md:
#   Gauss-Seidel V~ in [-0.0425, 0.1062] ft/s, h~ in [-0.3205, 0.0413] ft
#   Jacobi       V~ in [-0.0429, 0.1062] ft/s, h~ in [-0.3214, 0.0364] ft
# The bounds below sit just outside those, far inside Table I's (-1 < V~ < 0.35, -2 < h~ < 3).
BOUNDS = {"V_err_min": -0.05, "V_err_max": 0.12, "h_err_min": -0.35, "h_err_max": 0.05}


@pytest.mark.parametrize("scheme", ["gauss-seidel", "jacobi"])
def test_lqr_tracks_the_nominal_scenario_at_1ms(nominal_runs, scheme):
    out, _ = nominal_runs[scheme]
    m = out.metrics
    assert m["status"] == "ok", m["reason"]
    assert m["steps"] == 200_000 and m["sim_time"] == pytest.approx(200.0)
    assert BOUNDS["V_err_min"] < m["V_err_min"] and m["V_err_max"] < BOUNDS["V_err_max"]
    assert BOUNDS["h_err_min"] < m["h_err_min"] and m["h_err_max"] < BOUNDS["h_err_max"]
    assert abs(m["V_err_final"]) < 1e-3 and abs(m["h_err_final"]) < 1e-3  # integral action: no offset
    assert m["Phi_saturated_time"] == 0.0 and m["delta_e_saturated_time"] == 0.0


def test_schemes_differ_by_one_frame_of_latency_only(nominal_runs):
    gs, jac = nominal_runs["gauss-seidel"][0].result, nominal_runs["jacobi"][0].result
    dV = np.max(np.abs(gs.series("plant.V") - jac.series("plant.V")))
    assert 0 < dV < 0.01


def test_result_files_are_complete_and_readable(nominal_runs):
    out, d = nominal_runs["gauss-seidel"]
    metrics = json.loads((d / "metrics.json").read_text())
    assert all(k in metrics for k in REQUIRED_METRICS)
    assert metrics["real_time_factor"] > 0 and math.isfinite(metrics["wall_time"])
    data = read_csv(str(d / "result.csv"))
    assert data.dtype.names[0] == "time"
    assert {"plant.V", "reference.V_ref", "controller.Phi", "plant.delta_e_applied"} <= set(data.dtype.names)
    assert len(data) == 20_001 and data["time"][-1] == pytest.approx(200.0)
    np.testing.assert_array_equal(data["plant.h"], out.result.series("plant.h"))
    for png in ("tracking_V.png", "tracking_h.png", "iae.png", "commands.png"):
        assert (d / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (d / "critic_weights.png").exists()  # the LQR controller has no critic


@pytest.mark.parametrize("scenario", ["small-step", "large-maneuver"])
def test_other_scenarios_run_with_the_lqr(scenario, build_dir, tmp_path):
    out = run_scenario(scenario, tmp_path, controller="lqr", stop_time=30.0, build_dir=build_dir, figures=False)
    assert out.metrics["status"] == "ok", out.metrics["reason"]
    assert abs(out.metrics["V_err_max"]) < 1.0 and abs(out.metrics["h_err_min"]) < 3.0


def test_system_file_states_the_controller_contract_of_the_code():
    system = load_scenario("nominal").system
    assert system.contracts["controller"].inputs == CONTRACT_INPUTS
    assert system.contracts["controller"].outputs == CONTRACT_OUTPUTS


def test_every_scenario_file_loads():
    root = Path(__file__).resolve().parent.parent / "scenarios"
    from cosim.config.scenario import is_scenario

    names = sorted(p.stem for p in root.glob("*.toml") if is_scenario(p))
    assert names == ["large-maneuver", "nominal", "small-step"]
    for name in names:
        sc = load_scenario(name)
        assert sc.step == 1e-3 and sc.controller == "sacd"
        tomllib.loads((root / f"{name}.toml").read_text())
