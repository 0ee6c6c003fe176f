"""EmptySlave.fmu: the controller contract's variables and nothing behind them (benchmarks only).

What a pythonfmu FMU costs before any code of ours runs: pythonfmu's C++ side (the GIL, a
Python list per call, the method call, the log queue) around a set_real that stores nothing,
a do_step that returns and a get_real that hands back one list.
"""

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real

INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")
OUTPUTS = ("Phi", "delta_e")


class EmptySlave(Fmi2Slave):
    author = "hfv-cosim"
    description = "the controller contract's variables, nothing behind them (pythonfmu's own cost)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._out = [0.0, 0.0]
        for name in INPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.input, getter=lambda: 0.0,
                                        setter=lambda value: None))
        for name in OUTPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                        getter=lambda: 0.0))

    def set_real(self, vrs, values):
        pass

    def get_real(self, vrs):
        return self._out

    def do_step(self, current_time, step_size):
        return True
