"""LqrController.fmu: the LQR baseline behind the controller contract (a thin pythonfmu wrapper)."""

import json
import math
import os

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from controller import contract, lqr  # the builder bundles the laws under a unique name


class LqrController(Fmi2Slave):
    author = "hfv-cosim"
    description = ("LQR tracking controller with integral action on the V and h errors; gains designed "
                   "at build time on the plant FMU's linearization at trim")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        design = {}
        path = os.path.join(self.resources or "", "lqr_design.json")
        if os.path.exists(path):
            with open(path) as f:
                design = json.load(f)
        par = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        for name, what in (("Phi_trim", "trim fuel equivalence ratio"),
                           ("delta_e_trim", "trim elevator deflection [rad]"),
                           ("theta_trim", "trim pitch angle = angle of attack [rad]")):
            setattr(self, name, float(design.get(name, 0.0)))
            self.register_variable(Real(name, description=what, **par))
        gains = design.get("gains", {})
        for c in lqr.COMMANDS:
            for s in lqr.ERROR_STATES:
                name = lqr.gain_name(c, s)
                setattr(self, name, float(gains.get(name, 0.0)))
                self.register_variable(Real(name, description=f"gain from the {s} error to {c}", **par))
        for name in contract.CONTRACT_INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in contract.CONTRACT_OUTPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        for name in ("int_V", "int_h"):
            setattr(self, name, 0.0)
            self.register_variable(Real(name, description=f"integral of the {name[4:]} error",
                                        causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.law = None

    def exit_initialization_mode(self):
        gains = {lqr.gain_name(c, s): getattr(self, lqr.gain_name(c, s))
                 for c in lqr.COMMANDS for s in lqr.ERROR_STATES}
        try:
            self.law = lqr.LqrLaw(gains, self.Phi_trim, self.delta_e_trim, self.theta_trim)
        except ValueError as exc:
            self.log(str(exc), Fmi2Status.error)
            raise
        self.Phi, self.delta_e = self.Phi_trim, self.delta_e_trim  # bumpless: trim until the first sample

    def do_step(self, current_time, step_size):
        meas = (self.V, self.h, self.gamma, self.theta, self.Q, self.V_ref, self.h_ref, self.h_ref_dot)
        if not all(math.isfinite(v) for v in meas):
            bad = [n for n, v in zip(("V", "h", "gamma", "theta", "Q", "V_ref", "h_ref", "h_ref_dot"), meas)
                   if not math.isfinite(v)]
            self.log(f"non-finite input {', '.join(bad)} at t={current_time}", Fmi2Status.discard)
            return False
        self.Phi, self.delta_e = self.law.step(step_size, *meas)
        self.int_V, self.int_h = self.law.state()
        return True

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_law_state"] = self.law.state() if self.law else None
        return state

    def _set_fmu_state(self, state):
        law_state = state.pop("_law_state", None)
        super()._set_fmu_state(state)
        if self.law and law_state is not None:
            self.law.set_state(law_state)
