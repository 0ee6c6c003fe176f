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
