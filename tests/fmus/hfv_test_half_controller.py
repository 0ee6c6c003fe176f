"""A controller FMU that breaks the contract: it has Phi but no delta_e (for the master's checks)."""

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real

INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")


class HalfController(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.Phi = 0.27
        self.register_variable(Real("Phi", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        return True
