"""Co-simulation stepping: fourth-order convergence, partial sub-steps, CS against ME, rollback."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu
from scipy.integrate import solve_ivp

from plant_fmu.trim import PlantModel
from plant_fmu.variables import BY_NAME, STATES
from plant_fmu import codegen

# A perturbed start, so that the short period and both bending modes move.
START = {"Q_init": 0.01, "eta1_dot_init": 0.5, "eta2_dot_init": -0.5}
NOMINAL = np.array([BY_NAME[s].nominal for s in STATES])


def run_cs(make_instance, solver_step: float, comm_step: float, stop: float, **start) -> np.ndarray:
    """States at every communication point after t = 0 (one row each)."""
    inst = make_instance("cs", solver_step=solver_step, **{**START, **start})
    n = int(round(stop / comm_step))
    rows = []
    for k in range(n):
        inst.do_step(k * comm_step, comm_step)
        rows.append(inst.get(*STATES))
    return np.array(rows)


def amplitude_error(x: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Largest error of each state over the run, relative to that state's amplitude."""
    return np.max(np.abs(x - reference), axis=0) / np.max(np.abs(reference), axis=0)


@pytest.fixture(scope="module")
def reference(plant_fmu):
    """x at t = 0.1, 0.2, ... 1 s from the ME derivatives with a tight DOP853 (rtol 1e-11)."""
    with PlantModel(plant_fmu, START) as plant:
        x0 = np.array([plant.parameter(f"{s}_init") for s in STATES])
        u = np.array([plant.parameter("Phi"), plant.parameter("delta_e")])
        sol = solve_ivp(lambda t, x: plant.derivatives(x, u), (0.0, 1.0), x0, method="DOP853",
                        rtol=1e-11, atol=1e-12 * NOMINAL, t_eval=np.linspace(0.1, 1.0, 10))
    assert sol.success
    return sol.y.T


def test_cs_converges_with_fourth_order_as_the_internal_step_halves(make_instance, reference):
    steps = [0.004, 0.002, 0.001]
    errors = [np.max(np.abs(run_cs(make_instance, h, 0.1, 1.0) - reference) / NOMINAL) for h in steps]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 3.7) & (orders < 4.3)), (errors, orders)


def test_cs_with_the_default_step_agrees_with_me_reference(make_instance, reference):
    x = run_cs(make_instance, 1e-3, 0.1, 1.0)
    # Error relative to each signal's amplitude. Measured: rigid states <= 3e-10,
    # eta1 modes ~1.3e-8, eta2_dot 1.2e-6 (the 50 rad/s mode, omega2 h = 0.05).
    rel = amplitude_error(x, reference)
    rigid = [STATES.index(s) for s in ("V", "h", "gamma", "theta", "Q")]
    assert np.all(rel[rigid] < 1e-9), rel
    assert np.all(rel < 5e-6), rel


def test_communication_step_that_is_no_multiple_of_the_internal_step_is_integrated(make_instance, reference):
    # 2.5 ms over a 1 ms internal step: two full sub-steps and a partial one of 0.5 ms.
    x = run_cs(make_instance, 0.001, 0.0025, 1.0)[39::40]
    assert np.all(amplitude_error(x, reference) < 5e-6)
    # a communication step shorter than the internal step: one partial sub-step each
    x = run_cs(make_instance, 0.008, 0.0005, 1.0)[199::200]
    assert np.all(amplitude_error(x, reference) < 5e-6)


def test_equal_sub_steps_give_the_same_result_whatever_the_communication_step(make_instance):
    a = run_cs(make_instance, 0.01, 0.1, 1.0)[-1]
    b = run_cs(make_instance, 0.01, 0.01, 1.0)[-1]
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)


def test_fmpy_simulates_cs_and_me_and_they_agree(plant_fmu):
    cs = simulate_fmu(str(plant_fmu), fmi_type="CoSimulation", stop_time=2.0, output_interval=0.01,
                      start_values=START)
    me = simulate_fmu(str(plant_fmu), fmi_type="ModelExchange", stop_time=2.0, output_interval=0.01,
                      start_values=START, relative_tolerance=1e-10)
    assert cs["time"][-1] == pytest.approx(2.0) and me["time"][-1] == pytest.approx(2.0)
    for name in STATES:
        scale = BY_NAME[name].nominal
        assert np.max(np.abs(cs[name] - me[name])) / scale < 1e-6, name


def test_rollback_gives_the_identical_trajectory(make_instance):
    inst = make_instance("cs")
    for k in range(100):
        inst.do_step(k * 1e-3, 1e-3)
    state = inst.save()
    first = []
    for k in range(100, 200):
        inst.set(Phi=0.3, delta_e=0.2)
        inst.do_step(k * 1e-3, 1e-3)
        first.append(inst.get(*STATES))
    inst.restore(state)
    again = []
    for k in range(100, 200):
        inst.set(Phi=0.3, delta_e=0.2)
        inst.do_step(k * 1e-3, 1e-3)
        again.append(inst.get(*STATES))
    assert first == again
    inst.free_state(state)


def test_serialized_state_round_trips(make_instance):
    inst = make_instance("cs")
    for k in range(50):
        inst.do_step(k * 1e-3, 1e-3)
    blob = inst.serialize(inst.save())
    expected = []
    for k in range(50, 80):
        inst.do_step(k * 1e-3, 1e-3)
        expected.append(inst.get(*STATES))
    other = make_instance("cs", name="restored")
    other.restore(other.deserialize(blob))
    got = []
    for k in range(50, 80):
        other.do_step(k * 1e-3, 1e-3)
        got.append(other.get(*STATES))
    assert got == expected


def test_two_instances_with_different_parameters_are_independent(make_instance):
    a = make_instance("cs", name="a")
    b = make_instance("cs", name="b", m=330.0)
    c = make_instance("cs", name="c")
    for k in range(500):
        for inst in (a, b, c):
            inst.do_step(k * 1e-3, 1e-3)
    va, vb, vc = a.get("V")[0], b.get("V")[0], c.get("V")[0]
    assert va == vc
    assert vb != va
    assert a.get("m") == [300.0] and b.get("m") == [330.0]


def test_me_reports_states_derivatives_and_nominals(make_instance):
    import ctypes

    inst = make_instance("me")
    fmu = inst.fmu
    inst.to_continuous_time()
    x = (ctypes.c_double * len(STATES))()
    nominal = (ctypes.c_double * len(STATES))()
    dx = (ctypes.c_double * len(STATES))()
    fmu.getContinuousStates(x, len(STATES))
    fmu.getNominalsOfContinuousStates(nominal, len(STATES))
    inst.derivatives(dx, len(STATES))
    assert list(x) == inst.get(*STATES)
    assert list(nominal) == [BY_NAME[s].nominal for s in STATES]
    assert max(abs(v) for v in dx) < 1e-9  # the default start is the trim point
    assert list(dx) == pytest.approx(inst.get(*[f"der({s})" for s in STATES]), abs=1e-15)


@pytest.mark.parametrize("interface", ["CoSimulation", "ModelExchange"])
def test_fmi3_and_fmi2_trajectories_are_the_same_bits(plant_fmus, interface):
    """Same model, solver and inputs behind both glues: FMPy's run of each agrees to the last bit."""
    start = {"Q_init": 0.002, "sigma_V_meas": 1.0}
    outputs = [*STATES, "V_meas", "alpha", "T"]
    runs = [simulate_fmu(str(plant_fmus[v]), fmi_type=interface, stop_time=2.0, output_interval=0.01,
                         start_values=start, output=outputs) for v in (2, 3)]
    assert len(runs[0]) == len(runs[1]) == 201
    for name in outputs:
        assert np.array_equal(runs[1][name], runs[0][name]), name


@pytest.mark.parametrize("seed", [1e12, 2.5])
def test_a_serialized_state_with_an_integer_out_of_range_is_refused(make_instance, seed):
    """A state read from a file is checked: an Integer variable (the noise seed) must be a whole int32."""
    import struct

    from fmpy.fmi1 import FMICallException

    inst = make_instance("cs")
    blob = bytearray(inst.serialize(inst.save()))
    index = inst.vr["noise_seed"] - (codegen.FMI3_VR_BASE if inst.version == 3 else 0)  # its place in the table
    offset = 40 + 8 * index  # magic, interface, four ints, time, last time; then r[]
    assert struct.unpack_from("<d", blob, offset)[0] == 0.0
    struct.pack_into("<d", blob, offset, seed)
    with pytest.raises(FMICallException):
        inst.deserialize(bytes(blob))
    assert "not a state of this FMU" in inst.log.last(3)
