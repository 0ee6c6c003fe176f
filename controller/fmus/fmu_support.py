"""What every Python FMU wrapper of this project does the same way (pythonfmu side; no law here).

`LawSlave` turns a plain-Python law into an FMU: one FMU parameter per row of the law's
`fields()` (its defaults possibly baked in at build time as a JSON resource), Real inputs
and outputs, the law's hidden state in the saved FMU state, and every failure reported
through the FMU's log with the status the master acts on. `ControllerSlave` adds the
flight computer's contract. The builder bundles this module with the laws.
"""

from __future__ import annotations

import json
import math
import os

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
      law's step returns, in order), `internals` ({name: description} that `publish` sets);
    - `make_law(values)`, `initial_outputs()` (before the first step), `step_law(t, dt, inputs)`.
    """

    fields = staticmethod(lambda: [])
    inputs: tuple[str, ...] = ()
    law_inputs: tuple[str, ...] | None = None
    outputs: tuple[str, ...] = ()
    internals: dict[str, str] = {}
    descriptions: dict[str, str] = {}  # of inputs and outputs
    baked_file = ""  # a JSON file in resources/ with parameter defaults from the build

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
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
        for name in self.inputs:
            setattr(self, name, float(starts.get(name, 0.0)))
            self.register_variable(Real(name, causality=Fmi2Causality.input, description=self.descriptions.get(name)))
        for name, doc in [*((n, self.descriptions.get(n)) for n in self.outputs), *self.internals.items()]:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, description=doc, **OUTPUT))
        self.law = None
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

    def publish(self) -> None:
        """Copy the law's internals to their outputs (after every step)."""

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.start_time = start_time

    def exit_initialization_mode(self):
        values = {name: getattr(self, name) for name, *_ in self.fields()}
        try:
            self.law = self.make_law(values)
        except ValueError as exc:
            self.log(str(exc), Fmi2Status.error)
            raise
        self._set_outputs(self.initial_outputs())
        self.publish()

    def do_step(self, current_time, step_size):
        names = self.law_inputs if self.law_inputs is not None else self.inputs
        values = [getattr(self, n) for n in names]
        bad = [n for n, x in zip(names, values) if not math.isfinite(x)]
        if bad:
            self.log(f"non-finite input {', '.join(bad)} at t={current_time}", Fmi2Status.discard)
            return False
        if not (math.isfinite(step_size) and step_size > 0):
            self.log(f"step size must be positive and finite, got {step_size}", Fmi2Status.error)
            return False
        try:
            self._set_outputs(self.step_law(current_time, step_size, values))
        except (FloatingPointError, OverflowError, ValueError) as exc:
            self.log(f"t={current_time}: {exc}", Fmi2Status.discard)
            return False
        self.publish()
        return True

    def _set_outputs(self, values) -> None:
        for name, value in zip(self.outputs, values):
            setattr(self, name, value)

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_law_state"] = self.law.state() if self.law else None
        return state

    def _set_fmu_state(self, state):
        law_state = state.pop("_law_state", None)
        super()._set_fmu_state(state)
        if self.law and law_state is not None:
            self.law.set_state(law_state)


class ControllerSlave(LawSlave):
    """A flight computer: the controller contract's inputs and outputs; trim commands until the first sample."""

    inputs = contract.CONTRACT_INPUTS
    outputs = contract.CONTRACT_OUTPUTS

    def initial_outputs(self) -> tuple[float, float]:
        return self.Phi_trim, self.delta_e_trim  # bumpless
