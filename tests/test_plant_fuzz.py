"""Property-based misuse: random call sequences and values never crash the FMU, FMI 2.0 and FMI 3.0.

Every call goes straight to the C functions (no FMPy checks in between): NULL
instances and arrays, calls in the wrong state, wrong value references and value
counts, NaN, Inf, huge and negative values, random bytes as serialized states.
One state machine drives both FMUs through an adapter per FMI version, which says
each step of the machine in that version's API. Besides "no crash, a valid status":
a call on no instance is an Error; an instance that returned Error refuses every
call that would advance or change it until it is reset (or an FMU state restored);
a discarded step reports termination and where it stopped, and leaves readable states.
"""

from __future__ import annotations

import ctypes
import math
import subprocess
import sys
import textwrap
from ctypes import byref, c_bool, c_double, c_int, c_int32, c_size_t, c_void_p
from pathlib import Path
from typing import ClassVar

import pytest
from fmpy.fmi2 import fmi2EventInfo
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from plant_fmu import fmi2_ctypes, fmi3_ctypes
from plant_fmu.build import FMI_VERSIONS
from plant_fmu.fmi2_ctypes import LastSuccessfulTime, LogCapture, RawFmu2, Terminated
from plant_fmu.fmi3_ctypes import RawFmu3
from plant_fmu.variables import STATES

N_STATES = len(STATES)
OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3
ALL_STATUS = {0, 1, 2, 3, 4}

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-3, 1e-3, 0.1, 1.0, 7700.0, 85000.0, 1e300, -1e300]),
)
ints = st.one_of(st.integers(-2**31, 2**31 - 1), st.sampled_from([0, 1, -1, 42]))
# Which array of a get/set call is NULL (mostly none).
null_arrays = st.sampled_from((None, None, None, None, "vr", "values"))


def vr_array(refs):
    return (ctypes.c_uint32 * max(1, len(refs)))(*refs)


def c_array(ctype, values, size=None):
    return (ctype * max(1, size or 0, len(values)))(*values)


class Adapter:
    """The machine's steps in one FMI version's calls. A step that is one C function with the same arguments in
    both versions is named in CALLS; the others are methods."""

    version: ClassVar[int]
    # The ways to ask for an instance, and whether the FMU must refuse them (with the right token).
    KINDS: ClassVar[dict[str, bool]]
    CALLS: ClassVar[dict[str, str]]
    counts_values: ClassVar[bool]  # do get/set calls carry a value count (nValues)?
    # (step, NULL argument) that crash the FMU, left out of the machine so that it can look for other faults;
    # each has a test of its own below, in a child process.

    def __init__(self, md, lib):
        self.lib = lib
        self.inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
        refs = {v.name: v.valueReference for v in md.modelVariables}
        self.state_vrs = [refs[name] for name in STATES]  # as the description numbers them (FMI 3: positions)

    def __getattr__(self, step):
        try:
            return getattr(self.lib, self.CALLS[step])
        except KeyError:
            raise AttributeError(step) from None


class Fmi2(Adapter):
    version = 2
    KINDS: ClassVar = {"model exchange": False, "co-simulation": False, "unknown fmuType": True,
                       "no instance name": True}
    CALLS: ClassVar = {
        "free": "fmi2FreeInstance", "enter_init": "fmi2EnterInitializationMode",
        "exit_init": "fmi2ExitInitializationMode", "reset": "fmi2Reset", "terminate": "fmi2Terminate",
        "get_state": "fmi2GetFMUstate", "set_state": "fmi2SetFMUstate", "free_state": "fmi2FreeFMUstate",
        "serialized_size": "fmi2SerializedFMUstateSize", "serialize": "fmi2SerializeFMUstate",
        "deserialize": "fmi2DeSerializeFMUstate", "set_time": "fmi2SetTime", "set_states": "fmi2SetContinuousStates",
        "get_states": "fmi2GetContinuousStates", "get_derivatives": "fmi2GetDerivatives",
        "enter_event_mode": "fmi2EnterEventMode", "enter_continuous_time_mode": "fmi2EnterContinuousTimeMode"}
    counts_values = False

    def __init__(self, md, unzip_dir):
        super().__init__(md, RawFmu2(fmi2_ctypes.binary_path(unzip_dir, md.coSimulation.modelIdentifier)))
        self.token = md.guid
        # Not among fmi2_ctypes' signatures: typed here.
        self.fmi2SetInteger = self.lib.lib.fmi2SetInteger
        self.fmi2SetInteger.restype = c_int
        self.fmi2SetInteger.argtypes = [c_void_p, ctypes.POINTER(ctypes.c_uint32), c_size_t, ctypes.POINTER(c_int)]

    def logger(self, log: LogCapture):
        return byref(log.callbacks)

    def instantiate(self, logger, kind, token, logging):
        fmu_type = {"model exchange": 0, "unknown fmuType": 7}.get(kind, 1)
        name = None if kind == "no instance name" else b"fuzz"
        return self.lib.fmi2Instantiate(name, fmu_type, token.encode(), b"", logger, 0, int(logging))

    def start(self, c, model_exchange):
        codes = [self.lib.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), self.lib.fmi2EnterInitializationMode(c),
                 self.lib.fmi2ExitInitializationMode(c)]
        if model_exchange:
            codes += [self.update_discrete_states(c, False), self.lib.fmi2EnterContinuousTimeMode(c)]
        return codes

    def setup(self, c, tolerance, start, stop_defined, stop):
        return self.lib.fmi2SetupExperiment(c, tolerance is not None, tolerance or 0.0, start, int(stop_defined), stop)

    def set_debug_logging(self, c, on, categories):
        return self.lib.fmi2SetDebugLogging(c, int(on), len(categories), (ctypes.c_char_p * 4)(*categories))

    def set_real(self, c, vrs, n, values, n_values):
        return self.lib.fmi2SetReal(c, vrs, n, values)

    def get_real(self, c, vrs, n, out, n_values):
        return self.lib.fmi2GetReal(c, vrs, n, out)

    def set_integer(self, c, vrs, n, values, n_values):
        return self.fmi2SetInteger(c, vrs, n, values)

    def get_integer(self, c, vrs, n, out, n_values):
        return self.lib.fmi2GetInteger(c, vrs, n, out)

    def fmu_time(self, c):
        """(status, the FMU's time) as an importer can ask for it."""
        when = c_double()
        return self.lib.fmi2GetRealStatus(c, LastSuccessfulTime, byref(when)), when.value

    def do_step(self, c, t, h, null_outs):
        """(status, terminated, last successful time); the two asked for with the status functions."""
        code = self.lib.fmi2DoStep(c, t, h, 1)
        if code not in (OK, WARNING, DISCARD):
            return code, None, None
        terminated, last = c_int(), c_double()
        assert self.lib.fmi2GetBooleanStatus(c, Terminated, byref(terminated)) == OK
        assert self.lib.fmi2GetRealStatus(c, LastSuccessfulTime, byref(last)) == OK
        return code, bool(terminated.value), last.value

    def update_discrete_states(self, c, null_outs):
        return self.lib.fmi2NewDiscreteStates(c, None if null_outs else byref(fmi2EventInfo()))

    def completed_integrator_step(self, c, null_outs):
        """(status, terminateSimulation)."""
        a, b = c_int(), c_int()
        return self.lib.fmi2CompletedIntegratorStep(c, 1, None if null_outs else byref(a), byref(b)), bool(b.value)

    def queries(self, c):
        d, b, x = c_double(), c_int(), (c_double * N_STATES)()
        return [self.lib.fmi2GetNominalsOfContinuousStates(c, x, N_STATES), self.lib.fmi2GetEventIndicators(c, x, 0),
                self.lib.fmi2GetRealStatus(c, LastSuccessfulTime, byref(d)),
                self.lib.fmi2GetBooleanStatus(c, Terminated, byref(b)),
                self.lib.fmi2GetRealStatus(c, 0, byref(d))]  # not a status this FMU has: an Error


class Fmi3(Adapter):
    version = 3
    KINDS: ClassVar = {"model exchange": False, "co-simulation": False, "co-simulation, early return allowed": False,
                       "co-simulation with event mode": True, "co-simulation with intermediate variables": True,
                       "scheduled execution": True, "no instance name": True}
    CALLS: ClassVar = {
        "free": "fmi3FreeInstance", "exit_init": "fmi3ExitInitializationMode", "reset": "fmi3Reset",
        "terminate": "fmi3Terminate", "get_state": "fmi3GetFMUState", "set_state": "fmi3SetFMUState",
        "free_state": "fmi3FreeFMUState", "serialized_size": "fmi3SerializedFMUStateSize",
        "serialize": "fmi3SerializeFMUState", "deserialize": "fmi3DeserializeFMUState", "set_time": "fmi3SetTime",
        "set_states": "fmi3SetContinuousStates", "get_states": "fmi3GetContinuousStates",
        "get_derivatives": "fmi3GetContinuousStateDerivatives", "enter_event_mode": "fmi3EnterEventMode",
        "enter_continuous_time_mode": "fmi3EnterContinuousTimeMode",
        "set_real": "fmi3SetFloat64", "get_real": "fmi3GetFloat64", "set_integer": "fmi3SetInt32",
        "get_integer": "fmi3GetInt32"}
    counts_values = True  # nValues must be nvr (all variables are scalars), else an Error

    def __init__(self, md, unzip_dir):
        super().__init__(md, RawFmu3(fmi3_ctypes.binary_path(unzip_dir, md.coSimulation.modelIdentifier)))
        self.token = md.instantiationToken
        self.time_vr = next(v.valueReference for v in md.modelVariables if v.causality == "independent")

    def logger(self, log: LogCapture):
        return fmi3_ctypes.log_message(log)

    def instantiate(self, logger, kind, token, logging):
        name = None if kind == "no instance name" else b"fuzz"
        if kind == "model exchange":
            return self.lib.fmi3InstantiateModelExchange(name, token.encode(), b"", False, logging, None, logger)
        if kind == "scheduled execution":
            return self.lib.fmi3InstantiateScheduledExecution(name, token.encode(), b"", False, logging, None, logger,
                                                              None, None, None)
        required = RawFmu3.vrs([0, 1]) if kind == "co-simulation with intermediate variables" else None
        return self.lib.fmi3InstantiateCoSimulation(name, token.encode(), b"", False, logging,
                                                    kind == "co-simulation with event mode",
                                                    kind == "co-simulation, early return allowed",
                                                    required, 2 if required else 0, None, logger, None)

    def start(self, c, model_exchange):
        codes = [self.enter_init(c), self.lib.fmi3ExitInitializationMode(c)]
        if model_exchange:
            codes += [self.update_discrete_states(c, False), self.lib.fmi3EnterContinuousTimeMode(c)]
        return codes

    def setup(self, c, tolerance, start, stop_defined, stop):
        """FMI 3 sets the experiment up as it enters initialization mode."""
        return self.lib.fmi3EnterInitializationMode(c, tolerance is not None, tolerance or 0.0, start, stop_defined,
                                                    stop)

    def enter_init(self, c):
        return self.lib.fmi3EnterInitializationMode(c, False, 0.0, 0.0, False, 0.0)

    def set_debug_logging(self, c, on, categories):
        return self.lib.fmi3SetDebugLogging(c, on, len(categories), (ctypes.c_char_p * 4)(*categories))

    def fmu_time(self, c):
        """(status, the FMU's time): FMI 3 has it as a variable."""
        when = c_double()
        return self.lib.fmi3GetFloat64(c, RawFmu3.vrs([self.time_vr]), 1, byref(when), 1), when.value

    def do_step(self, c, t, h, null_outs):
        """(status, terminateSimulation, lastSuccessfulTime), the last two None where not written."""
        event, terminate, early, last = c_bool(), c_bool(), c_bool(), c_double(math.nan)
        outs = (None,) * 4 if null_outs else (byref(event), byref(terminate), byref(early), byref(last))
        code = self.lib.fmi3DoStep(c, t, h, True, *outs)
        if null_outs or code not in (OK, WARNING, DISCARD):
            return code, None, None
        assert not event.value and not early.value, "event handling or early return from an FMU that has neither"
        return code, terminate.value, last.value

    def update_discrete_states(self, c, null_outs):
        flags, when = [c_bool() for _ in range(5)], c_double()
        outs = [byref(f) for f in flags] + [byref(when)]
        if null_outs:
            outs[-1] = None
        return self.lib.fmi3UpdateDiscreteStates(c, *outs)

    def completed_integrator_step(self, c, null_outs):
        """(status, terminateSimulation)."""
        a, b = c_bool(), c_bool()
        return self.lib.fmi3CompletedIntegratorStep(c, True, None if null_outs else byref(a), byref(b)), b.value

    def queries(self, c):
        n, x = c_size_t(99), (c_double * N_STATES)()
        codes = [self.lib.fmi3GetNumberOfContinuousStates(c, byref(n))]
        assert codes[0] != OK or n.value == N_STATES
        codes += [self.lib.fmi3GetNumberOfEventIndicators(c, byref(n))]
        assert codes[1] != OK or n.value == 0
        return codes + [self.lib.fmi3GetNominalsOfContinuousStates(c, x, N_STATES),
                        self.lib.fmi3GetEventIndicators(c, x, 0),
                        self.lib.fmi3GetOutputDerivatives(c, RawFmu3.vrs([0]), 0, None, x, 0),
                        self.lib.fmi3EnterStepMode(c)]  # not provided (no event mode): an Error


ADAPTERS = {2: Fmi2, 3: Fmi3}


def make_machine(fmi: Adapter, n_reals: int):
    """The misuse machine for one FMU; n_reals: its number of variables (value references 0 .. n_reals - 1)."""
    value_refs = st.one_of(st.integers(0, n_reals + 1), st.sampled_from([2**32 - 1, 2**31, 1000]))
    count_offsets = st.sampled_from([0, 0, 0, 1, -1]) if fmi.counts_values else st.just(0)
    categories = st.lists(st.sampled_from([b"logCalls", b"logStatusError", b"logStatusWarning", b"nonsense", None]),
                          max_size=4)

    class PlantMisuse(RuleBasedStateMachine):
        def __init__(self):
            super().__init__()
            self.log = LogCapture()
            self.logger = fmi.logger(self.log)  # kept alive as long as the instance
            self.c = None
            self.states: list[tuple[ctypes.c_void_p, bool | None]] = []  # with: saved in the error state?
            self.errored: bool | None = False  # None: not known (a corrupted state was restored)
            self.last = 0

        def note(self, *codes: int) -> int:
            """Check and record the statuses of calls on the current instance (or on none)."""
            for code in codes:
                assert code in ALL_STATUS, f"status {code}"
                if self.c is None:
                    assert code == ERROR, "a call on no instance must be an Error"
                elif code == ERROR:
                    self.errored = True
            self.last = codes[-1]
            return self.last

        def refused_when_errored(self, code: int, what: str) -> None:
            if self.c is not None and self.errored:
                assert code == ERROR, f"{what} returned {code} on an instance in the error state"

        def free_states(self):
            for s, _ in self.states:
                fmi.free_state(self.c, byref(s))
            self.states.clear()

        def teardown(self):
            if self.c:
                self.free_states()
                fmi.free(self.c)

        @invariant()
        def status_is_a_valid_fmi_status(self):
            assert self.last in ALL_STATUS

        @rule(kind=st.sampled_from(sorted(fmi.KINDS)), good_token=st.booleans(), logging=st.booleans())
        def instantiate(self, kind, good_token, logging):
            if self.c:
                self.free_states()
                fmi.free(self.c)
            self.log.clear()
            self.c = fmi.instantiate(self.logger, kind, fmi.token if good_token else "{bad}", logging)
            self.errored = False
            if not good_token or fmi.KINDS[kind]:
                assert self.c is None
                assert self.log.last(ERROR), "an instantiation refused without a logged reason"
            else:
                assert self.c is not None

        @rule(model_exchange=st.booleans())
        def start_running(self, model_exchange):
            """A valid start, so that the sequences also reach stepping and continuous-time mode."""
            self.instantiate("model exchange" if model_exchange else "co-simulation", True, False)
            codes = fmi.start(self.c, model_exchange)
            assert codes == [OK] * len(codes)
            self.last = OK

        @rule()
        def free(self):
            if self.c:
                self.free_states()
                fmi.free(self.c)
            self.c = None

        @rule(tolerance=st.one_of(st.none(), floats), start=floats, stop=floats, stop_defined=st.booleans())
        def setup(self, tolerance, start, stop, stop_defined):
            code = self.note(fmi.setup(self.c, tolerance, start, stop_defined, stop))
            self.refused_when_errored(code, "setting the experiment up")
            if not math.isfinite(start):
                assert code == ERROR

        @rule()
        def enter_init(self):
            self.refused_when_errored(self.note(fmi.enter_init(self.c)), "entering initialization mode")

        @rule()
        def exit_init(self):
            self.refused_when_errored(self.note(fmi.exit_init(self.c)), "exiting initialization mode")

        @rule(on=st.booleans(), cats=categories)
        def debug_logging(self, on, cats):
            self.refused_when_errored(self.note(fmi.set_debug_logging(self.c, on, cats)), "set debug logging")

        @rule(pairs=st.lists(st.tuples(value_refs, floats), max_size=4), null=null_arrays, off=count_offsets)
        def set_real(self, pairs, null, off):
            vrs, vals = vr_array([p[0] for p in pairs]), c_array(c_double, [p[1] for p in pairs], len(pairs) + 1)
            n = len(pairs)
            code = self.note(fmi.set_real(self.c, None if null == "vr" else vrs, n,
                                          None if null == "values" else vals, max(0, n + off)))
            self.refused_when_errored(code, "a set call")
            if max(0, n + off) != n or (null and n):
                assert code == ERROR

        @rule(refs=st.lists(value_refs, max_size=6), null=null_arrays, off=count_offsets)
        def get_real(self, refs, null, off):
            n = len(refs)
            out = (c_double * (n + 1))()
            code = self.note(fmi.get_real(self.c, None if null == "vr" else vr_array(refs), n,
                                          None if null == "values" else out, max(0, n + off)))
            if max(0, n + off) != n or (null and n):
                assert code == ERROR
            if code == OK and not null:
                assert all(math.isfinite(out[i]) for i in range(n)), "FMU returned a non-finite value"

        @rule(pairs=st.lists(st.tuples(value_refs, ints), max_size=3), off=count_offsets, set_first=st.booleans())
        def integers(self, pairs, off, set_first):
            vrs, n = vr_array([p[0] for p in pairs]), len(pairs)
            if set_first:
                code = self.note(fmi.set_integer(self.c, vrs, n, c_array(c_int32, [p[1] for p in pairs], n + 1),
                                                 max(0, n + off)))
                self.refused_when_errored(code, "an integer set call")
            code = self.note(fmi.get_integer(self.c, vrs, n, (c_int32 * (n + 1))(), max(0, n + off)))
            if off and n + off >= 0:
                assert code == ERROR

        def step(self, t, h, null_outs=False) -> int:
            code, terminated, last = fmi.do_step(self.c, t, h, null_outs)
            self.refused_when_errored(self.note(code), "a step")
            if code in (OK, WARNING) and last is not None:
                assert last == t + h, f"lastSuccessfulTime {last} after a step from {t} by {h}"
            if code == DISCARD and last is not None:
                assert terminated, "a discarded step that does not terminate the simulation"
                assert t <= last <= t + h, f"lastSuccessfulTime {last} outside the step from {t} by {h}"
            if code == DISCARD:  # the last good state is kept, and readable
                out = (c_double * N_STATES)()
                assert fmi.get_real(self.c, vr_array(fmi.state_vrs), N_STATES, out, N_STATES) == OK
                assert all(math.isfinite(v) for v in out)
            return code

        @rule(at_fmu_time=st.booleans(), t=floats, h=floats, null_outs=st.sampled_from([False] * 5 + [True]))
        def do_step(self, at_fmu_time, t, h, null_outs):
            if at_fmu_time:
                code, when = fmi.fmu_time(self.c)
                if self.note(code) == OK:
                    t = when
            self.step(t, h, null_outs)

        # Random calls mostly leave an instance in the error state within a few calls: these two rules
        # drive a stretch of valid use (with inputs that may fly the vehicle out of its envelope), so that the
        # sequences also reach discards, extrapolation warnings and late states.
        @rule(inputs=st.lists(st.tuples(st.sampled_from(fmi.inputs), st.floats(-0.6, 1.2)), max_size=2),
              h=st.sampled_from([1e-3, 0.05, 0.5, 1.0]), steps=st.integers(1, 20), fresh=st.booleans())
        def co_simulation_stretch(self, inputs, h, steps, fresh):
            """From a fresh start or from wherever the sequence is."""
            if fresh:
                self.start_running(False)
            if inputs:
                n = len(inputs)
                self.note(fmi.set_real(self.c, vr_array([p[0] for p in inputs]), n,
                                       c_array(c_double, [p[1] for p in inputs]), n))
            for _ in range(steps):
                code, t = fmi.fmu_time(self.c)
                if self.note(code) != OK or self.step(t, h) not in (OK, WARNING):
                    break

        @rule(inputs=st.lists(st.tuples(st.sampled_from(fmi.inputs), st.floats(-0.6, 1.2)), max_size=2),
              h=st.sampled_from([1e-3, 0.01, 0.1]), steps=st.integers(1, 20), fresh=st.booleans())
        def model_exchange_stretch(self, inputs, h, steps, fresh):
            """Explicit Euler through the FMU, as a simple importer integrates (fresh, or from where it is)."""
            if fresh:
                self.start_running(True)
            if inputs:
                n = len(inputs)
                self.note(fmi.set_real(self.c, vr_array([p[0] for p in inputs]), n,
                                       c_array(c_double, [p[1] for p in inputs]), n))
            x, dx = (c_double * N_STATES)(), (c_double * N_STATES)()
            for k in range(steps):
                if self.note(fmi.get_states(self.c, x, N_STATES)) != OK:
                    break
                code = self.note(fmi.get_derivatives(self.c, dx, N_STATES))
                if code != OK:
                    break
                assert all(math.isfinite(v) for v in dx)
                for i in range(N_STATES):
                    x[i] += h * dx[i]
                if self.note(fmi.set_time(self.c, (k + 1) * h)) != OK:
                    break
                if self.note(fmi.set_states(self.c, x, N_STATES)) != OK:
                    break
                code, terminate = fmi.completed_integrator_step(self.c, False)
                if self.note(code) not in (OK, WARNING) or terminate:
                    break

        @rule()
        def get_state(self):
            s = ctypes.c_void_p()
            if self.note(fmi.get_state(self.c, byref(s))) == OK:
                self.states.append((s, self.errored))

        @precondition(lambda self: self.states)
        @rule(data=st.data())
        def set_state(self, data):
            s, errored = data.draw(st.sampled_from(self.states))
            if self.note(fmi.set_state(self.c, s)) == OK:
                self.errored = errored

        @precondition(lambda self: self.states)
        @rule(data=st.data())
        def free_state(self, data):
            i = data.draw(st.integers(0, len(self.states) - 1))
            s, _ = self.states.pop(i)
            assert self.note(fmi.free_state(self.c, byref(s))) == OK and not s

        @precondition(lambda self: self.states)
        @rule(flip=st.integers(0, 10_000), byte=st.integers(0, 255))
        def serialize_corrupt_and_restore(self, flip, byte):
            size = ctypes.c_size_t()
            if self.note(fmi.serialized_size(self.c, self.states[0][0], byref(size))) != OK:
                return
            buf = ctypes.create_string_buffer(size.value)
            assert self.note(fmi.serialize(self.c, self.states[0][0], buf, size.value)) == OK
            raw = bytearray(buf.raw)
            raw[flip % len(raw)] = byte
            s = ctypes.c_void_p()
            if self.note(fmi.deserialize(self.c, bytes(raw), len(raw), byref(s))) == OK:
                self.states.append((s, None))
                if self.note(fmi.set_state(self.c, s)) == OK:
                    self.errored = None

        @rule(junk=st.binary(max_size=64))
        def deserialize_junk(self, junk):
            s = ctypes.c_void_p()
            assert self.note(fmi.deserialize(self.c, junk, len(junk), byref(s))) == ERROR

        @rule()
        def reset(self):
            if self.note(fmi.reset(self.c)) == OK:
                self.errored = False

        @rule()
        def terminate(self):
            self.refused_when_errored(self.note(fmi.terminate(self.c)), "terminate")

        @rule(t=floats)
        def set_time(self, t):
            self.refused_when_errored(self.note(fmi.set_time(self.c, t)), "set time")

        @rule(xs=st.lists(floats, min_size=N_STATES, max_size=N_STATES), nx=st.sampled_from([N_STATES, 0, 3]),
              null=st.booleans())
        def set_states(self, xs, nx, null):
            code = self.note(fmi.set_states(self.c, None if null else c_array(c_double, xs), nx))
            self.refused_when_errored(code, "set continuous states")

        @rule(nx=st.sampled_from([N_STATES, 0, N_STATES + 3]), null=st.booleans())
        def get_derivatives(self, nx, null):
            dx = (c_double * (N_STATES + 3))()
            if self.note(fmi.get_derivatives(self.c, None if null else dx, nx)) == OK:
                assert all(math.isfinite(dx[i]) for i in range(nx))

        @rule(null_outs=st.sampled_from([False] * 5 + [True]))
        def model_exchange_events(self, null_outs):
            for what, call in (("enter event mode", lambda: fmi.enter_event_mode(self.c)),
                               ("update discrete states", lambda: fmi.update_discrete_states(self.c, null_outs)),
                               ("enter continuous-time mode", lambda: fmi.enter_continuous_time_mode(self.c)),
                               ("completed integrator step",
                                lambda: fmi.completed_integrator_step(self.c, null_outs)[0])):
                self.refused_when_errored(self.note(call()), what)

        @rule()
        def queries(self):
            self.note(*fmi.queries(self.c))

    return PlantMisuse


@pytest.mark.parametrize("version", FMI_VERSIONS, ids=lambda v: f"fmi{v}")
def test_random_call_sequences_never_crash_the_plant(plant_unzipped, version):
    md, unzip_dir = plant_unzipped[version]
    machine = make_machine(ADAPTERS[version](md, unzip_dir), len(md.modelVariables))
    machine.TestCase.settings = settings(max_examples=300, stateful_step_count=40, deadline=None,
                                         suppress_health_check=[HealthCheck.too_slow])
    machine.TestCase().runTest()


def _in_a_child(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=Path(__file__).resolve().parent.parent,
                          capture_output=True, text=True, timeout=60, check=False)


def test_fmi3_get_float64_with_a_null_value_reference_array_is_an_error(plant_unzipped):
    """Once a segfault the fuzzing found (the time check read vr[i] before the NULL check); run in a child
    process, so that a regression cannot take pytest down. FMI 2's fmi2GetReal returns Error here too."""
    md, unzip_dir = plant_unzipped[3]
    proc = _in_a_child(f"""
        import ctypes
        from plant_fmu.fmi2_ctypes import LogCapture
        from plant_fmu.fmi3_ctypes import RawFmu3, binary_path, log_message
        lib = RawFmu3(binary_path({str(unzip_dir)!r}, {md.coSimulation.modelIdentifier!r}))
        log = LogCapture()
        logger = log_message(log)
        c = lib.fmi3InstantiateCoSimulation(b"null", {md.instantiationToken!r}.encode(), b"", False, False, False,
                                            False, None, 0, None, logger, None)
        assert lib.fmi3EnterInitializationMode(c, False, 0.0, 0.0, False, 0.0) == 0
        assert lib.fmi3ExitInitializationMode(c) == 0
        out = (ctypes.c_double * 1)()
        print(lib.fmi3GetFloat64(c, None, 1, out, 1), log.last(3))
        lib.fmi3FreeInstance(c)
    """)
    assert proc.returncode == 0, f"the child died with {proc.returncode}: {proc.stderr[-2000:]}"
    status, message = proc.stdout.split(" ", 1)
    assert status == "3" and "NULL array" in message
