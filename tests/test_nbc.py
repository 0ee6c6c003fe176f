"""The NBC baseline: its RBF networks and laws by hand, the FMU, and its place in the closed loop."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
from fmpy import read_model_description
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.fuzzy import Axis
from controller.nbc import NbcLaw
from controller.nbc_params import NbcParameters, nbc_parameter_fields
from controller.sacd_params import parameter_fields as sacd_parameter_fields
from controller.rbf import GridRbf

from .test_controller_fmus import Slave
from .test_sacd_laws import sample


def test_grid_activations_are_products_of_one_dimensional_gaussians():
    axes = [Axis(0.0, 2.0, 3), Axis(-1.0, 1.0, 2, 0.5)]
    x = (0.4, 0.3)
    s = GridRbf(axes).activations(x)
    expected = [math.exp(-(x[0] - c0) ** 2 / 2.0) * math.exp(-(x[1] - c1) ** 2 / (2 * 1.0 ** 2))
                for c0 in (0.0, 1.0, 2.0) for c1 in (-1.0, 1.0)]
    np.testing.assert_allclose(s, expected, rtol=1e-14)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e5, 1e5), min_size=5, max_size=5))
def test_gathered_activations_are_the_kronecker_product_to_the_bit(x):
    rbf = NbcLaw(NbcParameters()).rbf
    assert (rbf.activations(x) == rbf.activations_reference(x)).all()
    odd = GridRbf([Axis(0.0, 2.0, 4), Axis(-1.0, 1.0, 1), Axis(0.0, 1.0, 2, 0.3)])
    assert (odd.activations(x[:3]) == odd.activations_reference(x[:3])).all()


def test_default_network_has_243_nodes_per_function():
    law = NbcLaw(NbcParameters())
    assert law.W.shape == (3, 243)


def test_first_commands_equal_the_trim_inputs():
    law = NbcLaw(NbcParameters(Phi_trim=0.27, delta_e_trim=0.22))
    assert law.step(1e-3, *sample()) == (pytest.approx(0.27, abs=1e-15), pytest.approx(0.22, abs=1e-15))


def test_weights_follow_the_sigma_modified_law_by_hand():
    p = NbcParameters()
    law = NbcLaw(p)
    law.step(1e-3, *sample())  # start
    s = law.rbf.activations((7702.0, 85000.0, 0.0, 0.0287, 0.0))
    w0 = law.W.copy()
    assert law.xi_V == 0.0  # the compensated error of this sample is the plain one
    law.step(0.01, *sample(V=7702.0))
    e_V = 2.0
    decay = math.exp(-p.gamma_V * p.sigma_V * 0.01)
    np.testing.assert_allclose(law.W[0], w0[0] * decay + s * e_V * (1 - decay) / p.sigma_V, rtol=1e-12)


def test_saturated_command_drives_the_auxiliary_error():
    p = NbcParameters(Phi_max=0.3)
    law = NbcLaw(p)
    law.step(1e-3, *sample())
    phi, _ = law.step(0.01, *sample(V=7690.0))  # a 10 ft/s deficit asks for Phi far above 0.3
    assert phi > 0.3
    decay = math.exp(-p.c_aux * 0.01)
    assert law.xi_V == pytest.approx((0.3 - phi) / p.c_aux * (1 - decay))
    off = NbcLaw(NbcParameters(Phi_max=0.3, aux=0))
    off.step(1e-3, *sample())
    off.step(0.01, *sample(V=7690.0))
    assert off.xi_V == 0.0


def test_state_round_trip_reproduces_the_trajectory():
    law = NbcLaw(NbcParameters())
    for k in range(20):
        law.step(1e-3, *sample(V=7700.0 + 0.1 * k))
    saved = law.state()
    first = [law.step(1e-3, *sample(V=7701.0)) for _ in range(10)]
    law.set_state(saved)
    assert [law.step(1e-3, *sample(V=7701.0)) for _ in range(10)] == first


def test_weight_norms_follow_every_update_and_restore():
    law = NbcLaw(NbcParameters())
    for k in range(5):
        law.step(1e-3, *sample(V=7700.0 + 0.3 * k))
    saved, then = law.state(), law.weight_norms()
    assert then == tuple(float(v) for v in np.linalg.norm(law.W, axis=1)) and law.weight_norms() == then
    law.step(1e-3, *sample(V=7702.0))
    assert law.weight_norms() != then
    assert law.weight_norms() == tuple(float(v) for v in np.linalg.norm(law.W, axis=1))
    law.set_state(saved)
    assert law.weight_norms() == then


@pytest.mark.parametrize("name, value", [("gamma_V", 0.0), ("sigma_Q", -1.0), ("c_aux", 0.0), ("aux", 2),
                                         ("kV1", -10.0)])
def test_invalid_parameters_are_refused(name, value):
    with pytest.raises(ValueError, match=name):
        NbcLaw(NbcParameters(**{name: value}))


@pytest.fixture(scope="module")
def nbc_fmu(build_dir):
    from cosim.config import catalog

    return catalog.controller("nbc", build_dir)


def test_nbc_fmu_validates_and_exposes_only_its_own_parameters(nbc_fmu):
    out = subprocess.run(["fmpy", "validate", str(nbc_fmu)], capture_output=True, text=True)
    assert "No problems found" in out.stdout, out.stdout + out.stderr
    md = read_model_description(str(nbc_fmu))
    params = [v.name for v in md.modelVariables if v.causality == "parameter"]
    assert params == [name for name, *_ in nbc_parameter_fields()]
    critics = {"variant", "KV", "AV0", "alphaZ", "b_V", "lV"}  # SACD's own: the critics, adaptation, variants
    assert critics <= {name for name, *_ in sacd_parameter_fields()} and not set(params) & critics
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type == "Real"}
    assert start["delta_e_max"] == pytest.approx(math.radians(30))


def test_nbc_fmu_refuses_a_non_finite_measurement(nbc_fmu):
    s = Slave(nbc_fmu, "nbc-nan")
    s.fmu.exitInitializationMode()
    s.set(V=7700.0, h=math.nan, V_ref=7700.0, h_ref=85000.0)
    assert s.fmu.dll.fmi2DoStep(s.fmu.component, 0.0, 1e-3, 1) == 2
    assert "non-finite input h" in s.log.last()


def test_nbc_fmu_refuses_invalid_parameters_at_initialization(nbc_fmu):
    s = Slave(nbc_fmu, "nbc-bad", gamma_Q=0.0)
    assert s.fmu.dll.fmi2ExitInitializationMode(s.fmu.component) >= 3
    assert any("NBC parameter gamma_Q = 0.0 must be positive" in r.message for r in s.log.records)
