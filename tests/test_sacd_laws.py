"""The SACD laws without FMI: each unit against hand-computed values, and the defects of the printed critic."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import critic
from controller.fuzzy import Axis, GridRuleBase
from controller.sacd import SacdLaw
from controller.sacd_altitude import AltitudeLaw
from controller.sacd_params import SacdParameters, parameter_fields
from controller.sacd_velocity import VelocityLaw

TRIM = dict(V=7700.0, h=85000.0, gamma=0.0, theta=0.0287, Q=0.0)


def sample(**kw):
    x = dict(TRIM, V_ref=7700.0, V_ref_dot=0.0, h_ref=85000.0, h_ref_dot=0.0, h_ref_ddot=0.0)
    x.update(kw)
    return (x["V"], x["h"], x["gamma"], x["theta"], x["Q"], x["V_ref"], x["V_ref_dot"], x["h_ref"],
            x["h_ref_dot"], x["h_ref_ddot"])


# Fuzzy basis.

def test_one_membership_function_is_one_rule_with_full_weight():
    assert GridRuleBase([Axis(0.0, 1.0, 1)]).wtw([123.0]) == 1.0


def test_two_memberships_by_hand():
    # Centres 0 and 1, sigma 1: at x = 0 the memberships are 1 and exp(-1/2).
    m = math.exp(-0.5)
    assert GridRuleBase([Axis(0.0, 1.0, 2)]).wtw([0.0]) == pytest.approx((1 + m * m) / (1 + m) ** 2, rel=1e-14)


def test_factorized_grid_equals_the_sum_over_every_rule():
    axes = [Axis(-1.0, 1.0, 3, 0.7), Axis(0.0, 10.0, 4)]
    x = [0.3, 6.1]
    mu = [[math.exp(-(xi - c) ** 2 / (2 * a.sigma() ** 2)) for c in a.centres()] for a, xi in zip(axes, x)]
    products = [m0 * m1 for m0 in mu[0] for m1 in mu[1]]
    w = [p / sum(products) for p in products]
    assert GridRuleBase(axes).wtw(x) == pytest.approx(sum(wi * wi for wi in w), rel=1e-13)


@given(st.floats(-1e12, 1e12))
def test_far_outside_the_envelope_the_basis_stays_finite(x):
    assert 0.0 < GridRuleBase([Axis(7000.0, 9000.0, 3)]).wtw([x]) <= 1.0


# Critic.

def test_critic_weight_rate_by_hand():
    # tanh basis at e = 0: dphi/de = K, u* = -K A / (2 r), sigma = -K^2 A / (2 r).
    u, lam = critic.correction("tanh", 0.2, 1.0, 1.0, 0.0)
    assert (u, lam) == (pytest.approx(-0.1), pytest.approx(0.2))
    # bracket = sigma A + 0 + r u^2 = -0.02 + 0.01; rate = -alpha sigma bracket = -0.5 * -0.02 * -0.01
    assert critic.weight_rate(0.5, 5.0, 1.0, 1.0, 0.0, u, lam) == pytest.approx(-1e-4)
    assert critic.weight_rates(0.5, [5.0], [1.0], [1.0], [0.0], [u], [lam]) == [pytest.approx(-1e-4)]


def test_printed_critic_pushes_the_same_way_whatever_the_sign_of_the_error():
    up, _ = critic.correction("tanh", 0.2, 1.0, 1.0, +2.0)
    down, _ = critic.correction("tanh", 0.2, 1.0, 1.0, -2.0)
    assert up == down < 0  # even in e: not feedback at all


def test_improved_critic_opposes_the_error():
    up, _ = critic.correction("tanh2", 0.2, 1.0, 1.0, +2.0)
    down, _ = critic.correction("tanh2", 0.2, 1.0, 1.0, -2.0)
    assert up < 0 < down and up == -down


def test_printed_critic_with_zero_initial_weight_never_learns():
    law = SacdLaw(SacdParameters(AV0=0.0, AZ1_0=0.0, AZ2_0=0.0, AZ3_0=0.0))
    for k in range(200):
        law.step(1e-3, *sample(V=7700.0 + 5 * math.sin(k / 10), h=85000.0 - 20.0))
    assert law.velocity.AV == 0.0 and law.altitude.AZ == [0.0, 0.0, 0.0]


# Velocity subsystem.

def test_velocity_law_by_hand():
    p = SacdParameters()
    law = VelocityLaw(p, "tanh", 1.0)
    law.int_V, law.phiV, law.AV = 0.1, 0.2, 1.0
    phi = law.command(V=7701.0, V_ref=7700.0, V_ref_dot=0.5, wtw=0.5)
    lam = 0.2 * (1 - math.tanh(0.2) ** 2)
    phi_opt = -0.5 * lam
    phi_s = -10 * 1 - 5.5 * 0.1 - 0.5 * 1 * 0.2 * 0.5 + 0.5
    assert (law.Phi_s, law.Phi_opt, phi) == (pytest.approx(phi_s), pytest.approx(phi_opt),
                                            pytest.approx(phi_s + phi_opt))
    law.advance(1e-3)
    sigma = lam * phi_opt
    rate_A = -0.5 * sigma * (sigma * 1.0 + 5 * 1.0 + 1.0 * phi_opt ** 2)
    decay = math.exp(-20 * 1e-3)
    assert law.int_V == pytest.approx(0.101)
    assert law.phiV == pytest.approx(0.2 * decay + 0.0125 / 20 * (1 - decay))
    assert law.AV == pytest.approx(1.0 + 1e-3 * rate_A)


def test_velocity_effectiveness_divides_the_command():
    p = SacdParameters()
    a, b = VelocityLaw(p, "tanh2", 1.0), VelocityLaw(p, "tanh2", 24.7)
    assert b.command(7702.0, 7700.0, 0.0, 0.3) == pytest.approx(a.command(7702.0, 7700.0, 0.0, 0.3) / 24.7)


# Altitude subsystem.

def test_altitude_law_first_sample_is_bumpless_and_gamma_d_by_hand():
    p = SacdParameters()
    law = AltitudeLaw(p, "tanh", 1.0, -1.0)
    de = law.command(h=85000.0, V=7700.0, gamma=0.0, theta=0.03, Q=0.001, h_ref=85000.0, h_ref_dot=77.0,
                     h_ref_ddot=0.1, V_ref_dot=0.0, wtw=0.4, preset_to=0.2189)
    assert law.gamma_d == pytest.approx(math.asin(0.01))
    assert de == pytest.approx(0.2189)
    assert law.theta_c == pytest.approx(0.03) and law.theta_d == pytest.approx(0.03)
    assert law.Q_c == pytest.approx(0.001) and law.Q_d == pytest.approx(0.001)


def test_altitude_command_filter_by_hand():
    p = SacdParameters()
    law = AltitudeLaw(p, "tanh", 1.0, -1.0)
    law.command(85000.0, 7700.0, 0.0, 0.03, 0.0, 85000.0, 0.0, 0.0, 0.0, 0.4, preset_to=0.2)
    law.theta_c = 0.05  # a new pitch command, held over the frame
    law.advance(0.1)
    assert law.theta_d == pytest.approx(0.05 + (0.03 - 0.05) * math.exp(-0.1 / 0.2))


# The whole controller.

@pytest.mark.parametrize("variant", ["paper", "improved"])
def test_first_commands_equal_the_trim_inputs(variant):
    law = SacdLaw(SacdParameters(variant=variant, Phi_trim=0.27, delta_e_trim=0.22))
    assert law.step(1e-3, *sample()) == (pytest.approx(0.27, abs=1e-15), pytest.approx(0.22, abs=1e-15))
    phi, de = law.step(1e-3, *sample())
    assert abs(phi - 0.27) < 1e-3 and abs(de - 0.22) < 1e-3


def test_saved_state_reproduces_the_trajectory():
    law = SacdLaw(SacdParameters())
    for k in range(50):
        law.step(1e-3, *sample(V=7700.0 + 0.01 * k))
    saved = law.state()
    first = [law.step(1e-3, *sample(V=7701.0, h=85003.0)) for _ in range(20)]
    law.set_state(saved)
    assert [law.step(1e-3, *sample(V=7701.0, h=85003.0)) for _ in range(20)] == first


@pytest.mark.parametrize("name, value", [("kV1", 0.0), ("rV", 0.0), ("rh2", -1.0), ("tau_th", 0.0),
                                         ("kQ2", -15.0), ("KV", math.nan), ("variant", "best"),
                                         ("delta_e_sign", 0.5), ("fz_h_n", 0), ("b_V", 0.0)])
def test_invalid_parameters_are_refused_with_their_name(name, value):
    with pytest.raises(ValueError, match=name):
        SacdLaw(SacdParameters(**{name: value}))


def test_every_parameter_has_a_description_and_a_default():
    for name, kind, default, doc in parameter_fields():
        assert doc and isinstance(default, kind), name


@given(st.lists(st.floats(-1e6, 1e6), min_size=10, max_size=10), st.floats(1e-4, 0.1))
@settings(max_examples=200, deadline=None)
def test_any_finite_sample_gives_finite_commands_or_a_clear_failure(values, dt):
    law = SacdLaw(SacdParameters())
    values[0] = abs(values[0]) + 1.0  # V > 0
    try:
        phi, de = law.step(dt, *values)
    except FloatingPointError as exc:
        assert "not finite" in str(exc)
    else:
        assert math.isfinite(phi) and math.isfinite(de)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=5, max_size=5))
def test_the_unrolled_fuzzy_basis_is_the_loop_to_the_bit(x):
    rules = SacdLaw(SacdParameters()).rules
    assert rules.wtw(x) == rules.wtw_reference(x)
    odd = GridRuleBase([Axis(-1.0, 1.0, 1), Axis(0.0, 3.0, 4, 0.6)])
    assert odd.wtw(x[:2]) == odd.wtw_reference(x[:2])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-10.0, 10.0), min_size=9, max_size=9))
def test_weight_rates_add_left_to_right(v):
    q, r, A, e, u, lam = [5.0, 4.0, 3.0], [1.0, 2.0, 0.5], v[0:3], v[3:6], v[6:9], [0.2, -0.1, 0.05]
    sigma = [li * ui for li, ui in zip(lam, u)]
    bracket = (((sigma[0] * A[0] + sigma[1] * A[1]) + sigma[2] * A[2])
               + ((q[0] * e[0] * e[0] + q[1] * e[1] * e[1]) + q[2] * e[2] * e[2])
               + ((r[0] * u[0] * u[0] + r[1] * u[1] * u[1]) + r[2] * u[2] * u[2]))
    assert critic.weight_rates(0.5, q, r, A, e, u, lam) == [-0.5 * s * bracket for s in sigma]


def test_a_grid_whose_constants_are_not_finite_keeps_the_loop():
    rules = GridRuleBase([Axis(0.0, 1e-154, 3, 1e-2)])  # 1 / (2 sigma^2) overflows
    assert math.isnan(rules.wtw([0.5])) and math.isnan(rules.wtw_reference([0.5]))
