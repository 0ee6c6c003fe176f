"""Property-based misuse: random call sequences and values never crash the FMU.

Every call goes straight to the C functions (no FMPy checks in between): NULL
instances, calls in the wrong state, wrong value references, NaN, Inf, huge and
negative values, random bytes as serialized states.
"""

from __future__ import annotations

import ctypes
import math

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule
from fmpy.fmi2 import fmi2EventInfo

from plant_fmu.fmi2_ctypes import LogCapture, RawFmu2, binary_path
from plant_fmu.variables import STATES

N_STATES = len(STATES)

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-3, 1e-3, 0.1, 1.0, 7700.0, 85000.0, 1e300, -1e300]),
)
value_refs = st.one_of(st.integers(0, 90), st.sampled_from([2**32 - 1, 2**31, 1000]))
ALL_STATUS = {0, 1, 2, 3, 4}


def make_machine(lib: RawFmu2, guid: str, n_reals: int):
    class PlantMisuse(RuleBasedStateMachine):
        def __init__(self):
            super().__init__()
            self.log = LogCapture()
            self.c = None
            self.states: list[ctypes.c_void_p] = []
            self.last = 0

        def teardown(self):
            if self.c:
                for s in self.states:
                    lib.fmi2FreeFMUstate(self.c, ctypes.byref(s))
                lib.fmi2FreeInstance(self.c)

        @invariant()
        def status_is_a_valid_fmi2_status(self):
            assert self.last in ALL_STATUS

        @rule(kind=st.sampled_from([0, 1, 7]), good_guid=st.booleans(), logging=st.booleans())
        def instantiate(self, kind, good_guid, logging):
            if self.c:
                lib.fmi2FreeInstance(self.c)
                self.states.clear()
            g = guid if good_guid else "{bad}"
            self.c = lib.fmi2Instantiate(b"fuzz", kind, g.encode(), b"", ctypes.byref(self.log.callbacks), 0,
                                         int(logging))
            if not good_guid or kind == 7:
                assert self.c is None

        @rule(kind=st.sampled_from([0, 1]))
        def start_running(self, kind):
            """A valid start, so that the sequences also reach stepping and continuous-time mode."""
            self.instantiate(kind, True, False)
            assert lib.fmi2SetupExperiment(self.c, 0, 0.0, 0.0, 0, 0.0) == 0
            assert lib.fmi2EnterInitializationMode(self.c) == 0
            assert lib.fmi2ExitInitializationMode(self.c) == 0
            if kind == 0:
                info = fmi2EventInfo()
                assert lib.fmi2NewDiscreteStates(self.c, ctypes.byref(info)) == 0
                assert lib.fmi2EnterContinuousTimeMode(self.c) == 0
            self.last = 0

        @rule()
        def free(self):
            if self.c:
                for s in self.states:
                    lib.fmi2FreeFMUstate(self.c, ctypes.byref(s))
                self.states.clear()
                lib.fmi2FreeInstance(self.c)
            self.c = None

        @rule(start=floats, stop=floats, stop_defined=st.booleans())
        def setup(self, start, stop, stop_defined):
            self.last = lib.fmi2SetupExperiment(self.c, 0, 0.0, start, int(stop_defined), stop)

        @rule()
        def enter_init(self):
            self.last = lib.fmi2EnterInitializationMode(self.c)

        @rule()
        def exit_init(self):
            self.last = lib.fmi2ExitInitializationMode(self.c)

        @rule(pairs=st.lists(st.tuples(value_refs, floats), max_size=4))
        def set_real(self, pairs):
            vrs = RawFmu2.vrs([p[0] for p in pairs])
            vals = RawFmu2.reals([p[1] for p in pairs])
            self.last = lib.fmi2SetReal(self.c, vrs, len(pairs), vals)

        @rule(refs=st.lists(value_refs, max_size=6))
        def get_real(self, refs):
            out = (ctypes.c_double * max(1, len(refs)))()
            self.last = lib.fmi2GetReal(self.c, RawFmu2.vrs(refs), len(refs), out)
            if self.last == 0:
                assert all(math.isfinite(out[i]) for i in range(len(refs))), "FMU returned a non-finite value"

        @rule(at_fmu_time=st.booleans(), t=floats, h=floats)
        def do_step(self, at_fmu_time, t, h):
            if at_fmu_time and self.c:
                when = ctypes.c_double()
                if lib.fmi2GetRealStatus(self.c, 2, ctypes.byref(when)) == 0:
                    t = when.value
            self.last = lib.fmi2DoStep(self.c, t, h, 1)

        @rule()
        def get_state(self):
            s = ctypes.c_void_p()
            self.last = lib.fmi2GetFMUstate(self.c, ctypes.byref(s))
            if self.last == 0:
                self.states.append(s)

        @precondition(lambda self: self.states)
        @rule(data=st.data())
        def set_state(self, data):
            s = data.draw(st.sampled_from(self.states))
            self.last = lib.fmi2SetFMUstate(self.c, s)

        @precondition(lambda self: self.states)
        @rule(flip=st.integers(0, 10_000), byte=st.integers(0, 255))
        def serialize_corrupt_and_restore(self, flip, byte):
            size = ctypes.c_size_t()
            if lib.fmi2SerializedFMUstateSize(self.c, self.states[0], ctypes.byref(size)) != 0:
                return
            buf = ctypes.create_string_buffer(size.value)
            assert lib.fmi2SerializeFMUstate(self.c, self.states[0], buf, size.value) == 0
            raw = bytearray(buf.raw)
            raw[flip % len(raw)] = byte
            s = ctypes.c_void_p()
            self.last = lib.fmi2DeSerializeFMUstate(self.c, bytes(raw), len(raw), ctypes.byref(s))
            if self.last == 0:
                self.states.append(s)
                self.last = lib.fmi2SetFMUstate(self.c, s)

        @rule(junk=st.binary(max_size=64))
        def deserialize_junk(self, junk):
            s = ctypes.c_void_p()
            self.last = lib.fmi2DeSerializeFMUstate(self.c, junk, len(junk), ctypes.byref(s))
            if self.c:
                assert self.last == 3

        @rule()
        def reset(self):
            self.last = lib.fmi2Reset(self.c)

        @rule()
        def terminate(self):
            self.last = lib.fmi2Terminate(self.c)

        @rule(t=floats)
        def set_time(self, t):
            self.last = lib.fmi2SetTime(self.c, t)

        @rule(xs=st.lists(floats, min_size=N_STATES, max_size=N_STATES), nx=st.sampled_from([N_STATES, 0, 3]))
        def set_states(self, xs, nx):
            self.last = lib.fmi2SetContinuousStates(self.c, RawFmu2.reals(xs), nx)

        @rule(nx=st.sampled_from([N_STATES, 0, N_STATES + 3]))
        def get_derivatives(self, nx):
            dx = (ctypes.c_double * 12)()
            self.last = lib.fmi2GetDerivatives(self.c, dx, nx)
            if self.last == 0:
                assert all(math.isfinite(dx[i]) for i in range(nx))

        @rule()
        def model_exchange_events(self):
            info = fmi2EventInfo()
            a, b = ctypes.c_int(), ctypes.c_int()
            for code in (lib.fmi2EnterEventMode(self.c), lib.fmi2NewDiscreteStates(self.c, ctypes.byref(info)),
                         lib.fmi2EnterContinuousTimeMode(self.c),
                         lib.fmi2CompletedIntegratorStep(self.c, 1, ctypes.byref(a), ctypes.byref(b))):
                assert code in ALL_STATUS
            self.last = code

        @rule()
        def statuses(self):
            d, b = ctypes.c_double(), ctypes.c_int()
            for code in (lib.fmi2GetRealStatus(self.c, 2, ctypes.byref(d)),
                         lib.fmi2GetBooleanStatus(self.c, 3, ctypes.byref(b)),
                         lib.fmi2GetRealStatus(self.c, 0, ctypes.byref(d))):
                assert code in ALL_STATUS
            self.last = code

    return PlantMisuse


def test_random_call_sequences_never_crash_the_plant(plant_dir, plant_md):
    lib = RawFmu2(binary_path(plant_dir, plant_md.coSimulation.modelIdentifier))
    machine = make_machine(lib, plant_md.guid, len(plant_md.modelVariables))
    machine.TestCase.settings = settings(max_examples=300, stateful_step_count=40, deadline=None,
                                         suppress_health_check=[HealthCheck.too_slow])
    machine.TestCase().runTest()
