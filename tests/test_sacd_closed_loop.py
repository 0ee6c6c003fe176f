"""SACD as the flight computer: the nominal scenario meets the bounds we reached, inside the paper's Table I.

Every communication point is recorded here, so no peak escapes between two records.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.reporting.metrics import run_metrics
from cosim.jobs.run import prepare

TABLE_I = {"V": (-1.0, 0.35), "h": (-2.0, 3.0)}
# Measured at 1 ms, Gauss-Seidel, nominal (docs/reproduction.md); the bounds sit a few percent outside.
REACHED = {
    "sacd": {"V": (-0.0017, 0.0134), "h": (-1.30, 1.24)},  # measured [-0.00159, 0.01274], [-1.236, 1.173]
    "sacd-improved": {"V": (-0.0179, 0.0127), "h": (-1.33, 1.15)},  # [-0.01702, 0.01208], [-1.263, 1.093]
}


def closed_loop(controller, build_dir, scenario="nominal", **kw):
    sc, master = prepare(scenario, controller=controller, build_dir=build_dir, **kw)
    result = master.run(sc.stop_time, sc.step, sc.scheme, sc.start_time, record_every=1)
    return result, run_metrics(result, sc.system.tracking, sc.system.commands)


@pytest.fixture(scope="module", params=["sacd", "sacd-improved"])
def nominal(request, build_dir):
    return request.param, *closed_loop(request.param, build_dir)


def test_nominal_meets_the_bounds_reached_and_table_i(nominal):
    controller, result, m = nominal
    assert m["status"] == "ok", m["reason"]
    assert m["steps"] == 200_000
    for ch in ("V", "h"):
        lo, hi = REACHED[controller][ch]
        assert lo < m[f"{ch}_err_min"] and m[f"{ch}_err_max"] < hi, (ch, m[f"{ch}_err_min"], m[f"{ch}_err_max"])
        assert TABLE_I[ch][0] < lo and hi < TABLE_I[ch][1]
    assert m["Phi_saturated_time"] == 0.0 and m["delta_e_saturated_time"] == 0.0


def test_critic_weights_stay_bounded_and_settle(nominal):
    controller, result, _ = nominal
    for name in ("controller.AV", "controller.AZ1", "controller.AZ2", "controller.AZ3"):
        a = result.series(name)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0 + 1e-6), name
        rate_end = abs(a[-1] - a[-1001]) / 1.0  # over the last second
        assert rate_end < 1e-3, name
        if controller == "sacd":
            # The printed critic decays as A' = -c A^3 at small errors: monotone, towards 0.
            assert np.all(np.diff(a) <= 1e-12) and 0.9 < a[-1] < 1.0


def test_first_commands_are_the_trim_inputs_in_the_loop(nominal):
    _, result, _ = nominal
    assert result.series("controller.Phi")[0] == pytest.approx(result.series("plant.Phi_applied")[0], abs=1e-12)
    assert abs(result.series("plant.theta")[1] - result.series("plant.theta")[0]) < 1e-6


@pytest.mark.parametrize("scenario", ["small-step", "large-maneuver"])
def test_other_scenarios_run_to_the_end_with_sacd(scenario, build_dir):
    result, m = closed_loop("sacd", build_dir, scenario)
    assert m["status"] == "ok", m["reason"]
    assert result.end_time == pytest.approx(result.stop_time)
    # Measured: small-step V~ [-0.00016, 0.0013], h~ [-0.095, 0.174]; large V~ [-0.0078, 0.063], h~ [-3.64, 3.48].
    bounds = {"small-step": (0.002, 0.2), "large-maneuver": (0.07, 3.8)}[scenario]
    assert max(abs(m["V_err_min"]), abs(m["V_err_max"])) < bounds[0]
    assert max(abs(m["h_err_min"]), abs(m["h_err_max"])) < bounds[1]
