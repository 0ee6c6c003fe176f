"""The reference prefilter law, without FMI: exact discretization, frame independence, bad parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from controller.reference import Prefilter, expm3


@given(st.lists(st.floats(-50, 50), min_size=9, max_size=9))
@settings(max_examples=50, deadline=None)
def test_expm3_matches_scipy(values):
    m = [values[0:3], values[3:6], values[6:9]]
    np.testing.assert_allclose(expm3(m), expm(np.array(m)), rtol=1e-10, atol=1e-10 * np.abs(expm(np.array(m))).max())


def test_step_response_matches_the_ode():
    f = Prefilter(7700.0, [(0.0, 7800.0)])
    zeta, w = f.zeta, f.omega
    sol = solve_ivp(lambda t, x: [x[1], w * w * (7800.0 - x[0]) - 2 * zeta * w * x[1]], (0, 100),
                    [7700.0, 0.0], rtol=1e-12, atol=1e-9, dense_output=True)
    t = 0.0
    for _ in range(100):
        f.advance(t, 1.0)
        t += 1.0
        x, dx = sol.sol(t)
        assert f.x == pytest.approx(x, abs=1e-7)
        assert f.dx == pytest.approx(dx, abs=1e-9)
    _, dx, ddx = f.outputs(t)
    assert ddx == pytest.approx(w * w * (7800.0 - f.x) - 2 * zeta * w * dx)


def test_reference_does_not_depend_on_the_frame():
    coarse, fine = (Prefilter(0.0, [(0.3, 1.0), (2.05, -1.0)]) for _ in range(2))
    for k in range(40):
        coarse.advance(0.1 * k, 0.1)
    for k in range(4000):
        fine.advance(1e-3 * k, 1e-3)
    assert coarse.x == pytest.approx(fine.x, abs=1e-12)
    assert coarse.dx == pytest.approx(fine.dx, abs=1e-12)


def test_a_step_inside_a_frame_splits_the_frame():
    split = Prefilter(0.0, [(0.5, 1.0)])
    split.advance(0.0, 1.0)
    manual = Prefilter(0.0, [(0.5, 1.0)])
    manual.advance(0.0, 0.5)
    manual.advance(0.5, 0.5)
    assert split.state() == pytest.approx(manual.state(), abs=1e-15)
    assert split.x > 0


def test_command_at_its_step_time_is_in_force():
    f = Prefilter(1.0, [(2.0, 3.0), (1.0, 2.0)])
    assert [f.command(t) for t in (0.0, 1.0, 1.5, 2.0, 9.0)] == [1.0, 2.0, 2.0, 3.0, 3.0]


@pytest.mark.parametrize("kwargs", [dict(zeta=0.0), dict(omega=-1.0), dict(zeta=math.nan), dict(initial=math.inf),
                                    dict(steps=[(math.nan, 1.0)])])
def test_invalid_prefilter_parameters_are_refused(kwargs):
    args = dict(initial=0.0, steps=[])
    args.update(kwargs)
    with pytest.raises(ValueError):
        Prefilter(**args)
