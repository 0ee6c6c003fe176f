"""Template of the test controller FMUs that misbehave on purpose (conftest.test_fmu builds them).

MODE: "crash" kills its process at t = 0.5 s, "discard" refuses to go on at t = 0.5 s, "hang" sleeps
there, "half" has no delta_e output (it breaks the contract). The builder gives each mode its own
module and class name, since two Python FMUs with one module name cannot share a process.
"""

import os
import time

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real
from pythonfmu.enums import Fmi2Status

MODE = "crash"
INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")


class MisbehavingController(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.Phi, self.delta_e = 0.268061, 0.21892
        for name in ("Phi",) if MODE == "half" else ("Phi", "delta_e"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        if current_time >= 0.5:
            if MODE == "crash":
                os.abort()  # what a segfaulting native controller does to its host
            if MODE == "hang":
                time.sleep(3600)
            if MODE == "discard":
                self.log("test controller gives up at t = 0.5 s", Fmi2Status.discard)
                return False
        return True
