"""What every Python FMU wrapper of this project does the same way (pythonfmu side; no law here).

`LawSlave` turns a plain-Python law into an FMU: one FMU parameter per row of the law's
`fields()` (its defaults possibly baked in at build time as a JSON resource), Real inputs
and outputs, the law's hidden state in the saved FMU state, and every failure reported
through the FMU's log with the status the master acts on. `ControllerSlave` adds the
flight computer's contract. The builder bundles this module with the laws.
"""

from __future__ import annotations

import json
import os
from functools import partial
from math import inf as INF, isfinite
from operator import itemgetter
from typing import Callable

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from . import contract  # the laws package this module is bundled into
from .start_values import START_VALUES_FILE, parse_start_values

PARAMETER = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
OUTPUT = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
KINDS = {float: Real, int: Integer, str: String}


class LawSlave(Fmi2Slave):
    """A law behind FMI. Subclasses give `fields`, `inputs`, `outputs`, `make_law` and what differs.

    - `fields()`: (name, type, default, description) of every parameter;
    - `inputs` (all registered; `law_inputs`, a subset the law's step takes), `outputs` (what the
      law's step returns, in order), `internals` ({name: (description, getter of the law)}: outputs
      read from the law when an importer asks, not copied after every step);
    - `make_law(values)`, `initial_outputs()` (before the first step), `step_law(t, dt, inputs)`.

    The per-step path is lean (docs/controllers.md, "What the FMU frame costs"): inputs and outputs
    live in two lists, `set_real`/`get_real` of the importer's usual value-reference lists are one
    list comparison and a slice, and the internals are computed only when read.
    """

    fields = staticmethod(lambda: [])
    inputs: tuple[str, ...] = ()
    law_inputs: tuple[str, ...] | None = None
    outputs: tuple[str, ...] = ()
    internals: dict[str, tuple[str, Callable]] = {}
    descriptions: dict[str, str] = {}  # of inputs and outputs
    baked_file = ""  # a JSON file in resources/ with parameter defaults from the build

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        release_at_exit(self.resources, type(self).__name__)
        baked = {}
        path = os.path.join(self.resources or "", self.baked_file)
        if self.baked_file and os.path.exists(path):
            with open(path) as f:
                baked = json.load(f)
        baked = self.baked_defaults(baked)
        path = os.path.join(self.resources or "", START_VALUES_FILE)  # values an exporter bound into this copy
        bound = {}
        if self.resources and os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                bound = parse_start_values(f.read())
        unknown = sorted(set(bound) - {name for name, *_ in self.fields()})
        if unknown:
            raise ValueError(f"{START_VALUES_FILE}: {unknown[0]} is not a parameter of this FMU")
        for name, kind, default, doc in self.fields():
            setattr(self, name, kind(bound.get(name, baked.get(name, default))))
            self.register_variable(KINDS[kind](name, description=doc, **PARAMETER))
        starts = baked.get("input_starts", {})  # the inputs' start values (controllers: the trim point)
        self._in = [float(starts.get(name, 0.0)) for name in self.inputs]
        self._out = [0.0] * len(self.outputs)
        self._readers: dict[int, Callable[[], float]] = {}  # value reference -> getter, every Real
        self._writers: dict[int, Callable[[float], None]] = {}  # value reference -> setter, settable Reals
        for i, name in enumerate(self.inputs):
            var = Real(name, causality=Fmi2Causality.input, description=self.descriptions.get(name),
                       getter=partial(_item, self, "_in", i), setter=partial(_set_item, self, "_in", i))
            self.register_variable(var)
        for i, name in enumerate(self.outputs):
            self.register_variable(Real(name, description=self.descriptions.get(name), **OUTPUT,
                                        getter=partial(_item, self, "_out", i),
                                        setter=partial(_set_item, self, "_out", i)))
        self._frozen: dict[str, float] | None = None  # internals as a restored FMU state had them
        self._internal_at: dict[int, Callable] = {}  # value reference -> reader of the law, every internal
        for name, (doc, read) in self.internals.items():
            var = Real(name, description=doc, **OUTPUT, getter=partial(self._internal, name, read))
            self.register_variable(var)
            self._internal_at[var.value_reference] = read
        for vr, var in self.vars.items():
            if isinstance(var, Real):
                self._readers[vr] = var.getter
                if var.setter is not None:
                    self._writers[vr] = var.setter
        first_in = len(self.vars) - len(self.internals) - len(self.outputs) - len(self.inputs)
        self._in_vrs = list(range(first_in, first_in + len(self.inputs)))
        self._out_vrs = list(range(first_in + len(self.inputs), first_in + len(self.inputs) + len(self.outputs)))
        names = self.law_inputs if self.law_inputs is not None else self.inputs
        picked = [self.inputs.index(n) for n in names]
        self._pick = (None if names == self.inputs else itemgetter(*picked) if len(picked) > 1
                      else lambda values: (values[picked[0]],))
        self._law_input_names = names
        self._getters: dict[tuple[int, ...], Callable[[], list[float]]] = {}
        self.law = None
        self._law_step = None
        self.start_time = 0.0

    def baked_defaults(self, baked: dict) -> dict:
        """{parameter: default} from the baked JSON resource (override to reshape it)."""
        return baked

    def make_law(self, values: dict):
        raise NotImplementedError

    def initial_outputs(self) -> tuple[float, ...]:
        return tuple(0.0 for _ in self.outputs)

    def step_law(self, t: float, dt: float, inputs: list[float]) -> tuple[float, ...]:
        return self.law.step(dt, *inputs)

    def _internal(self, name: str, read: Callable) -> float:
        if self._frozen is not None:
            return self._frozen[name]
        return float(read(self.law)) if self.law is not None else 0.0

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """Set Real variables; the importer's list of all inputs in order is one list assignment."""
        if vrs == self._in_vrs and len(values) == len(vrs):
            self._in = [*values]  # our own list, whatever the caller keeps or passed
            return
        writers = self._writers
        for vr, value in zip(vrs, values):
            write = writers.get(vr)
            if write is None:
                raise TypeError(f"Variable with valueReference={vr} is not of type Real or cannot be set!")
            write(value)

    def get_real(self, vrs: list[int]) -> list[float]:
        """Get Real variables; a list of value references seen before reuses its compiled reader."""
        if vrs == self._out_vrs:
            return self._out[:]  # a copy: a caller that keeps or edits it cannot reach the outputs
        key = tuple(vrs)
        get = self._getters.get(key)
        if get is None:
            get = self._getters[key] = self._compile_getter(key)
        return get()

    def _compile_getter(self, vrs: tuple[int, ...]) -> Callable[[], list[float]]:
        readers = []
        for vr in vrs:
            read = self._readers.get(vr)
            if read is None:
                raise TypeError(f"Variable with valueReference={vr} is not of type Real!")
            readers.append(read)
        general = lambda: [float(read()) for read in readers]  # noqa: E731
        # What a recorder asks for, outputs and internals, straight from the lists and the law.
        out_at, internal_at = {vr: i for i, vr in enumerate(self._out_vrs)}, self._internal_at
        if not all(vr in out_at or vr in internal_at for vr in vrs):
            return general
        items = [(out_at.get(vr, -1), internal_at.get(vr)) for vr in vrs]

        def get() -> list[float]:
            law = self.law
            if law is None or self._frozen is not None:
                return general()
            out = self._out
            return [out[i] if read is None else float(read(law)) for i, read in items]

        return get

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.start_time = start_time

    def exit_initialization_mode(self):
        values = {name: getattr(self, name) for name, *_ in self.fields()}
        try:
            self.law = self.make_law(values)
        except ValueError as exc:
            self.log(str(exc), Fmi2Status.error)
            raise
        self._out = [float(v) for v in self.initial_outputs()]
        self._frozen = None  # internals come from this new law now
        # The law's own step when step_law is not overridden: one Python call less per step.
        self._law_step = self.law.step if type(self).step_law is LawSlave.step_law else None

    def do_step(self, current_time, step_size):
        values = self._in if self._pick is None else self._pick(self._in)
        if not isfinite(sum(values)):  # one sum: finite unless an input is not (or the sum overflows)
            bad = [n for n, x in zip(self._law_input_names, values) if not isfinite(x)]
            if bad:
                self.log(f"non-finite input {', '.join(bad)} at t={current_time}", Fmi2Status.discard)
                return False
        if not 0.0 < step_size < INF:  # NaN fails too
            self.log(f"step size must be positive and finite, got {step_size}", Fmi2Status.error)
            return False
        try:
            law_step = self._law_step
            out = [*(law_step(step_size, *values) if law_step is not None
                     else self.step_law(current_time, step_size, values))]
        except (FloatingPointError, OverflowError, ValueError) as exc:
            self.log(f"t={current_time}: {exc}", Fmi2Status.discard)
            return False
        if len(out) != len(self._out):  # pythonfmu's getReal would read past the list
            self.log(f"t={current_time}: the law returned {len(out)} outputs, not {len(self._out)}",
                     Fmi2Status.error)
            return False
        self._out = out
        self._frozen = None
        return True

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_law_state"] = self.law.state() if self.law else None
        return state

    def _set_fmu_state(self, state):
        state = dict(state)  # pythonfmu passes the saved state itself, to every restore of it: leave it whole
        law_state = state.pop("_law_state", None)
        frozen = {name: state.pop(name) for name in self.internals if name in state}
        super()._set_fmu_state(state)
        if self.law and law_state is not None:
            self.law.set_state(law_state)
        self._frozen = frozen if len(frozen) == len(self.internals) else None


_RELEASED_AT_EXIT: set[str] = set()  # the FMU binaries of this process whose release is registered


def release_at_exit(resources: str | None, model_identifier: str) -> None:
    """Have the C runtime call this FMU binary's `finalizePythonInterpreter` at exit, before pythonfmu's
    static holding the interpreter helper is destroyed (docs/master.md, "Process exit with Python FMUs").

    pythonfmu's library destructor makes that call only after the C++ runtime has freed the helper's
    block, which corrupts the heap of a C host (fmusim, a tool's loader) at exit. exit() runs its
    handlers last-registered first, and the static was registered when the binary was loaded: this
    handler, registered at the first instantiation, runs before it. The pointer is then empty and
    both later calls do nothing. A Python host (this tool, FMPy) that already emptied it loses nothing.
    """
    if os.name != "posix" or not resources:
        return
    binary = os.path.join(os.path.dirname(os.path.abspath(resources)), "binaries", "linux64",
                          f"{model_identifier}.so")
    if binary in _RELEASED_AT_EXIT or not os.path.exists(binary):
        return
    import ctypes  # only here: the per-step path needs none of it

    try:
        # RTLD_NODELETE: the binary stays mapped until exit whatever dlclose follows, so the handler's
        # address stays valid (pythonfmu's binary is non-deletable anyway, by its STB_GNU_UNIQUE symbols).
        lib = ctypes.CDLL(binary, mode=os.RTLD_NOLOAD | os.RTLD_NOW | os.RTLD_NODELETE)
        release = ctypes.cast(lib.finalizePythonInterpreter, ctypes.c_void_p).value
    except (OSError, AttributeError):
        return  # not loaded from there, or not pythonfmu's binary: nothing of ours to order
    # atexit() itself is no exported symbol of glibc; it registers through __cxa_atexit with no DSO.
    # The handler takes no argument; the null one it is given is harmless in the C calling conventions.
    register = ctypes.CDLL(None).__cxa_atexit
    register.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    if register(release, None, None) == 0:
        _RELEASED_AT_EXIT.add(binary)


def _item(owner, attr: str, i: int) -> float:
    return getattr(owner, attr)[i]


def _set_item(owner, attr: str, i: int, value: float) -> None:
    getattr(owner, attr)[i] = float(value)


class ControllerSlave(LawSlave):
    """A flight computer: the controller contract's inputs and outputs; trim commands until the first sample."""

    inputs = contract.CONTRACT_INPUTS
    outputs = contract.CONTRACT_OUTPUTS

    def initial_outputs(self) -> tuple[float, float]:
        return self.Phi_trim, self.delta_e_trim  # bumpless
