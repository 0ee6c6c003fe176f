"""What every controller FMU wrapper of this project does the same way (pythonfmu side, no laws here).

- `ContractSlave`: registers the controller contract's inputs and outputs, reads the
  defaults baked in at build time, and saves the law's hidden state with the FMU state.
"""

from __future__ import annotations

import json
import os

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real

from . import contract

PARAMETER = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
OUTPUT = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)


class ContractSlave(Fmi2Slave):
    """A pythonfmu slave with the contract's variables; subclasses set `self.law` (state()/set_state())."""

    baked_file = ""  # a JSON file in resources/ with parameter defaults from the build

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.baked = {}
        path = os.path.join(self.resources or "", self.baked_file)
        if self.baked_file and os.path.exists(path):
            with open(path) as f:
                self.baked = json.load(f)
        self.law = None

    def register_contract(self, extra_outputs: dict[str, str]) -> None:
        """Contract inputs and outputs, then the extra outputs {name: description}, in that order."""
        for name in contract.CONTRACT_INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in contract.CONTRACT_OUTPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, **OUTPUT))
        for name, doc in extra_outputs.items():
            setattr(self, name, 0.0)
            self.register_variable(Real(name, description=doc, **OUTPUT))

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_law_state"] = self.law.state() if self.law else None
        return state

    def _set_fmu_state(self, state):
        law_state = state.pop("_law_state", None)
        super()._set_fmu_state(state)
        if self.law and law_state is not None:
            self.law.set_state(law_state)


class LawSlave(ContractSlave):
    """A controller whose law takes (dt, every contract input) and returns (Phi, delta_e).

    Subclasses give `fields` (name, type, default, doc of every parameter), `internals`
    (extra outputs), `make_law(values)` and `publish()` (copy the law's internals to outputs).
    """

    fields = staticmethod(lambda: [])
    internals: dict[str, str] = {}

    def __init__(self, **kwargs):
        from pythonfmu import Integer, String

        super().__init__(**kwargs)
        kinds = {float: Real, int: Integer, str: String}
        for name, kind, default, doc in self.fields():
            setattr(self, name, kind(self.baked.get(name, default)))
            self.register_variable(kinds[kind](name, description=doc, **PARAMETER))
        self.register_contract(self.internals)

    def make_law(self, values: dict):
        raise NotImplementedError

    def publish(self) -> None:
        pass

    def exit_initialization_mode(self):
        from pythonfmu.enums import Fmi2Status

        values = {name: getattr(self, name) for name, *_ in self.fields()}
        try:
            self.law = self.make_law(values)
        except ValueError as exc:
            self.log(str(exc), Fmi2Status.error)
            raise
        self.Phi, self.delta_e = self.Phi_trim, self.delta_e_trim  # bumpless: trim until the first sample
        self.publish()

    def do_step(self, current_time, step_size):
        import math

        from pythonfmu.enums import Fmi2Status

        meas = [getattr(self, n) for n in contract.CONTRACT_INPUTS]
        bad = [n for n, x in zip(contract.CONTRACT_INPUTS, meas) if not math.isfinite(x)]
        if bad:
            self.log(f"non-finite input {', '.join(bad)} at t={current_time}", Fmi2Status.discard)
            return False
        if not (math.isfinite(step_size) and step_size > 0):
            self.log(f"step size must be positive, got {step_size}", Fmi2Status.error)
            return False
        try:
            self.Phi, self.delta_e = self.law.step(step_size, *meas)
        except (FloatingPointError, OverflowError, ValueError) as exc:
            self.log(f"t={current_time}: {exc}", Fmi2Status.discard)
            return False
        self.publish()
        return True
