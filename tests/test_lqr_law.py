"""The LQR baseline, without FMI: Riccati solution, closed-loop stability on the full plant, bumpless law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from controller.lqr import COMMANDS, ERROR_STATES, RIGID_STATES, LqrLaw, care, design, gain_name
from plant_fmu.trim import linearize, trim
from plant_fmu.variables import STATES


@pytest.fixture(scope="module")
def linearization(plant_fmu):
    point = trim(plant_fmu)
    return point, *linearize(plant_fmu, point)


def test_care_matches_scipy():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 5))
    b = rng.normal(size=(5, 2))
    q, r = np.eye(5), np.diag([2.0, 0.5])
    np.testing.assert_allclose(care(a, b, q, r), solve_continuous_are(a, b, q, r), rtol=1e-8, atol=1e-10)


def test_gains_stabilize_the_full_flexible_plant(linearization):
    _, a, b = linearization
    gains = design(a, b, STATES)
    k = np.array([[gains[gain_name(c, s)] for s in ERROR_STATES] for c in COMMANDS])
    idx = [STATES.index(s) for s in RIGID_STATES]
    n = len(STATES)
    closed = np.zeros((n + 2,) * 2)
    kx = np.zeros((2, n))
    kx[:, idx] = k[:, :5]
    closed[:n, :n] = a - b @ kx
    closed[:n, n:] = -b @ k[:, 5:]
    closed[n, STATES.index("V")] = closed[n + 1, STATES.index("h")] = 1.0
    # The actuator states are frozen while their lags are off: two poles at 0, not feedback.
    act = [STATES.index("Phi_act"), STATES.index("delta_e_act")]
    keep = [i for i in range(n + 2) if i not in act]
    poles = np.linalg.eigvals(closed[np.ix_(keep, keep)])
    # Open loop has the short-period pole at +1.69; closed loop (with the bending modes) is stable.
    assert poles.real.max() < -0.1


def test_law_at_trim_with_zero_errors_commands_trim():
    gains = {gain_name(c, s): 0.5 for c in COMMANDS for s in ERROR_STATES}
    law = LqrLaw(gains, Phi_trim=0.268, delta_e_trim=0.219, theta_trim=0.0287)
    assert law.step(1e-3, 7700.0, 85000.0, 0.0, 0.0287, 0.0, 7700.0, 85000.0, 0.0) == pytest.approx((0.268, 0.219))


def test_law_against_hand_computed_values():
    gains = {gain_name(c, s): 0.0 for c in COMMANDS for s in ERROR_STATES}
    gains.update(K_Phi_V=0.1, K_Phi_int_V=0.01, K_delta_e_h=-0.2, K_delta_e_gamma=-3.0, K_delta_e_theta=2.0)
    law = LqrLaw(gains, Phi_trim=0.3, delta_e_trim=0.2, theta_trim=0.03)
    # V error -2 ft/s, h error +1 ft, climbing reference: gamma_ref = asin(77/7700) = asin(0.01).
    phi, de = law.step(0.5, 7698.0, 85001.0, 0.004, 0.035, 0.0, 7700.0, 85000.0, 77.0)
    g_ref = math.asin(0.01)
    assert phi == pytest.approx(0.3 - 0.1 * -2.0)
    assert de == pytest.approx(0.2 - (-0.2 * 1.0 - 3.0 * (0.004 - g_ref) + 2.0 * (0.035 - 0.03 - g_ref)))
    assert law.state() == pytest.approx([-1.0, 0.5])  # the integrators advance after the sample
    phi2, _ = law.commands(7698.0, 85001.0, 0.004, 0.035, 0.0, 7700.0, 85000.0, 77.0)
    assert phi2 == pytest.approx(0.3 - 0.1 * -2.0 - 0.01 * -1.0)


def test_missing_or_non_finite_gains_are_refused():
    with pytest.raises(ValueError, match="K_Phi_V"):
        LqrLaw({}, 0.3, 0.2, 0.03)
    gains = {gain_name(c, s): 0.0 for c in COMMANDS for s in ERROR_STATES}
    gains["K_delta_e_Q"] = math.nan
    with pytest.raises(ValueError, match="K_delta_e_Q"):
        LqrLaw(gains, 0.3, 0.2, 0.03)
