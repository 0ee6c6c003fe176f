"""Misuse and failure: the FMU returns the right status, logs why, and never crashes."""

from __future__ import annotations

import ctypes
import math

import pytest

from plant_fmu.fmi2_ctypes import CoSimulation, LastSuccessfulTime, LogCapture, ModelExchange, RawFmu2, Terminated, \
    binary_path
from plant_fmu.variables import STATES

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3


class Raw:
    """One plant instance driven through the bare C functions."""

    def __init__(self, lib: RawFmu2, md, vr, kind=CoSimulation, guid=None):
        self.lib, self.vr, self.log = lib, vr, LogCapture()
        self.c = lib.fmi2Instantiate(b"raw", kind, (guid or md.guid).encode(), b"",
                                     ctypes.byref(self.log.callbacks), 0, 0)

    def init(self, **params) -> int:
        assert self.lib.fmi2SetupExperiment(self.c, 0, 0.0, 0.0, 0, 0.0) == OK
        if params and self.set(**params) != OK:
            return ERROR
        assert self.lib.fmi2EnterInitializationMode(self.c) == OK
        return self.lib.fmi2ExitInitializationMode(self.c)

    def set(self, **values) -> int:
        return self.lib.fmi2SetReal(self.c, RawFmu2.vrs([self.vr[k] for k in values]), len(values),
                                    RawFmu2.reals(list(values.values())))

    def get(self, *names):
        out = (ctypes.c_double * len(names))()
        status = self.lib.fmi2GetReal(self.c, RawFmu2.vrs([self.vr[k] for k in names]), len(names), out)
        return status, list(out)

    def step(self, t, h) -> int:
        return self.lib.fmi2DoStep(self.c, t, h, 1)

    def free(self):
        if self.c:
            self.lib.fmi2FreeInstance(self.c)
            self.c = None


@pytest.fixture(scope="module")
def lib(plant_dir, plant_md):
    return RawFmu2(binary_path(plant_dir, plant_md.coSimulation.modelIdentifier))


@pytest.fixture
def raw(lib, plant_md, vr):
    made = []

    def make(kind=CoSimulation, guid=None):
        r = Raw(lib, plant_md, vr, kind, guid)
        made.append(r)
        return r

    yield make
    for r in made:
        r.free()


def test_calls_on_a_null_instance_return_error(lib):
    x = (ctypes.c_double * len(STATES))()
    assert lib.fmi2DoStep(None, 0.0, 1e-3, 1) == ERROR
    assert lib.fmi2GetReal(None, RawFmu2.vrs([0]), 1, x) == ERROR
    assert lib.fmi2SetReal(None, RawFmu2.vrs([0]), 1, x) == ERROR
    assert lib.fmi2EnterInitializationMode(None) == ERROR
    assert lib.fmi2Terminate(None) == ERROR
    assert lib.fmi2GetDerivatives(None, x, len(STATES)) == ERROR
    lib.fmi2FreeInstance(None)


def test_a_wrong_guid_is_refused_with_a_logged_reason(raw):
    r = raw(guid="{00000000-0000-0000-0000-000000000000}")
    assert r.c is None
    assert "GUID" in r.log.last(ERROR)


def test_an_illegal_call_sequence_is_an_error_until_reset(raw):
    r = raw()
    assert r.step(0.0, 1e-3) == ERROR
    assert "fmi2DoStep: not allowed in state Instantiated" in r.log.last(ERROR)
    assert r.lib.fmi2EnterInitializationMode(r.c) == ERROR  # the instance is now in the error state
    assert r.lib.fmi2Reset(r.c) == OK
    assert r.init() == OK
    assert r.step(0.0, 1e-3) == OK


def test_a_wrong_value_reference_is_an_error(raw):
    r = raw()
    assert r.init() == OK
    out = (ctypes.c_double * 1)()
    assert r.lib.fmi2GetReal(r.c, RawFmu2.vrs([10_000]), 1, out) == ERROR
    assert "unknown value reference 10000" in r.log.last(ERROR)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_input_is_refused_and_named(raw, value):
    r = raw()
    assert r.init() == OK
    assert r.set(Phi=value) == ERROR
    assert "for Phi is not finite" in r.log.last(ERROR)


def test_a_non_finite_parameter_is_refused_before_initialization(raw):
    r = raw()
    assert r.lib.fmi2SetupExperiment(r.c, 0, 0.0, 0.0, 0, 0.0) == OK
    assert r.set(CL_a=math.nan) == ERROR
    assert "CL_a" in r.log.last(ERROR)


def test_outputs_cannot_be_set_and_fixed_parameters_not_after_initialization(raw):
    r = raw()
    assert r.init() == OK
    assert r.set(alpha=0.1) == ERROR
    assert "alpha is calculated" in r.log.last(ERROR)
    r2 = raw()
    assert r2.init() == OK
    assert r2.set(m=310.0) == ERROR
    assert "m is a fixed parameter" in r2.log.last(ERROR)


@pytest.mark.parametrize("params, reason", [
    ({"solver_step": 0.0}, "solver_step"),
    ({"m": 0.0}, "mass m"),
    ({"Phi_min": 2.0}, "Phi_min"),
    ({"V_init": -1.0}, "velocity"),
    ({"theta_init": 2.0}, "angle of attack"),
])
def test_invalid_parameters_are_refused_at_initialization(raw, params, reason):
    r = raw()
    assert r.init(**params) == ERROR
    assert reason in r.log.last(ERROR)


def test_a_communication_point_that_is_not_the_fmu_time_is_an_error(raw):
    r = raw()
    assert r.init() == OK
    assert r.step(0.5, 1e-3) == ERROR
    assert "differs from the FMU's time" in r.log.last(ERROR)


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan])
def test_a_non_positive_or_nan_step_is_an_error(raw, h):
    r = raw()
    assert r.init() == OK
    assert r.step(0.0, h) == ERROR


def test_leaving_the_envelope_is_a_discard_with_terminated_status_and_reason(raw):
    r = raw()
    assert r.init() == OK
    assert r.set(delta_e=-0.5) == OK  # full nose-up elevator: the vehicle pitches past 90 deg alpha
    t, status = 0.0, OK
    while status == OK and t < 60:
        status = r.step(t, 0.01)
        t = round(t + 0.01, 10)
    assert status == DISCARD
    assert "left its envelope" in r.log.last(DISCARD)
    terminated = ctypes.c_int(0)
    last = ctypes.c_double(0)
    assert r.lib.fmi2GetBooleanStatus(r.c, Terminated, ctypes.byref(terminated)) == OK and terminated.value == 1
    assert r.lib.fmi2GetRealStatus(r.c, LastSuccessfulTime, ctypes.byref(last)) == OK
    assert t - 0.01 <= last.value < t
    status, values = r.get(*STATES, "alpha")
    assert status == OK and all(math.isfinite(v) for v in values)
    assert abs(values[-1]) < math.pi / 2  # the last good state, not the one outside
    assert r.lib.fmi2Terminate(r.c) == OK
    assert r.step(last.value, 0.01) == ERROR  # no step once terminated


def test_a_saved_state_recovers_from_a_discard(raw):
    r = raw()
    assert r.init() == OK
    state = ctypes.c_void_p()
    assert r.lib.fmi2GetFMUstate(r.c, ctypes.byref(state)) == OK
    r.set(delta_e=-0.5)
    t, status = 0.0, OK
    while status == OK:
        status = r.step(t, 0.1)
        t = round(t + 0.1, 10)
    assert r.lib.fmi2SetFMUstate(r.c, state) == OK
    assert r.step(0.0, 0.1) == OK
    assert r.lib.fmi2FreeFMUstate(r.c, ctypes.byref(state)) == OK


def test_reset_returns_to_the_start(raw):
    r = raw()
    assert r.init() == OK
    assert r.set(delta_e=0.25) == OK
    for k in range(100):
        assert r.step(k * 0.01, 0.01) == OK
    assert r.lib.fmi2Reset(r.c) == OK
    assert r.init() == OK
    fresh = raw()
    assert fresh.init() == OK
    for k in range(100):
        assert r.step(k * 0.01, 0.01) == OK and fresh.step(k * 0.01, 0.01) == OK
    assert r.get(*STATES) == fresh.get(*STATES)


def test_garbage_is_not_accepted_as_a_serialized_state(raw):
    r = raw()
    assert r.init() == OK
    state = ctypes.c_void_p()
    blob = b"\x00" * 64
    assert r.lib.fmi2DeSerializeFMUstate(r.c, blob, len(blob), ctypes.byref(state)) == ERROR
    assert "expected" in r.log.last(ERROR)


def test_a_cs_state_does_not_restore_into_an_me_instance(raw):
    cs, me = raw(CoSimulation), raw(ModelExchange)
    assert cs.init() == OK and me.init() == OK
    state = ctypes.c_void_p()
    assert cs.lib.fmi2GetFMUstate(cs.c, ctypes.byref(state)) == OK
    size = ctypes.c_size_t()
    assert cs.lib.fmi2SerializedFMUstateSize(cs.c, state, ctypes.byref(size)) == OK
    buf = ctypes.create_string_buffer(size.value)
    assert cs.lib.fmi2SerializeFMUstate(cs.c, state, buf, size.value) == OK
    other = ctypes.c_void_p()
    assert me.lib.fmi2DeSerializeFMUstate(me.c, buf.raw, size.value, ctypes.byref(other)) == ERROR
    cs.lib.fmi2FreeFMUstate(cs.c, ctypes.byref(state))


def test_me_rejects_non_finite_states_and_discards_outside_the_envelope(raw):
    r = raw(ModelExchange)
    assert r.init() == OK
    from fmpy.fmi2 import fmi2EventInfo

    info = fmi2EventInfo()
    assert r.lib.fmi2NewDiscreteStates(r.c, ctypes.byref(info)) == OK
    assert r.lib.fmi2EnterContinuousTimeMode(r.c) == OK
    x = (ctypes.c_double * len(STATES))()
    dx = (ctypes.c_double * len(STATES))()
    assert r.lib.fmi2GetContinuousStates(r.c, x, len(STATES)) == OK
    x[0] = -100.0  # V < 0
    assert r.lib.fmi2SetContinuousStates(r.c, x, len(STATES)) == OK
    assert r.lib.fmi2GetDerivatives(r.c, dx, len(STATES)) == DISCARD
    assert "velocity" in r.log.last(DISCARD)
    enter, term = ctypes.c_int(), ctypes.c_int()
    assert r.lib.fmi2CompletedIntegratorStep(r.c, 1, ctypes.byref(enter), ctypes.byref(term)) == OK
    assert term.value == 1
    x[0] = math.nan
    assert r.lib.fmi2SetContinuousStates(r.c, x, len(STATES)) == ERROR
    assert "V is not finite" in r.log.last(ERROR)


def test_debug_logging_logs_calls_and_refuses_unknown_categories(raw):
    r = raw()
    cats = (ctypes.c_char_p * 1)(b"logCalls")
    assert r.lib.fmi2SetDebugLogging(r.c, 1, 1, cats) == OK
    assert r.init() == OK
    assert any(rec.message == "fmi2ExitInitializationMode" for rec in r.log.records)
    bad = (ctypes.c_char_p * 1)(b"nonsense")
    assert r.lib.fmi2SetDebugLogging(r.c, 1, 1, bad) == ERROR
    assert "unknown log category 'nonsense'" in r.log.last(ERROR)
