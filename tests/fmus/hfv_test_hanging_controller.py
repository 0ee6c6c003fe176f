"""A controller FMU that obeys the contract, then hangs at t = 0.5 s (for the campaign's time limit)."""

import time

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real

INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")


class HangingController(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.Phi, self.delta_e = 0.268061, 0.21892
        for name in ("Phi", "delta_e"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        if current_time >= 0.5:
            time.sleep(3600)
        return True
