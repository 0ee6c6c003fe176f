"""A hand-tuned PID flight computer for the HFV closed loop: the worked example of docs/controllers.md.

Build it:  python -m pythonfmu build -f examples/pid_controller.py --dest build/
Check it:  hfv-cosim check-controller build/PidController.fmu
Gate it:   hfv-cosim gate --controller build/PidController.fmu --max-V-err 0.35 --max-h-err 3
"""

import math

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")
GAINS = {  # name: (default, what it is)
    "Phi_trim": (0.268061, "trim fuel equivalence ratio"), "delta_e_trim": (0.218920, "trim elevator [rad]"),
    "theta_trim": (0.028727, "trim pitch angle [rad]"),
    "kV": (0.1, "Phi per ft/s of V error"), "kVi": (0.05, "Phi per ft of integrated V error"),
    "kh": (0.3, "climb-rate demand per ft of h error [1/s]"), "khi": (0.01, "the same, on the integrated error [1/s2]"),
    "kg": (10.0, "pitch lead per rad of flight-path error"),
    "kth": (5.0, "elevator per rad of pitch error"), "kq": (2.0, "elevator per rad/s of pitch rate"),
}


class PidController(Fmi2Slave):
    description = "PID example controller: velocity PI on Phi, altitude PI -> flight path -> pitch on delta_e"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, (value, doc) in GAINS.items():
            setattr(self, name, value)
            self.register_variable(Real(name, description=doc, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed))
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("Phi", "delta_e"):
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.int_V = self.int_h = 0.0

    def exit_initialization_mode(self):
        self.Phi, self.delta_e = self.Phi_trim, self.delta_e_trim  # start at trim

    def do_step(self, current_time, step_size):
        if not all(math.isfinite(getattr(self, n)) for n in INPUTS) or self.V <= 0:
            self.log(f"bad measurement at t={current_time}", Fmi2Status.discard)
            return False
        e_V, e_h = self.V - self.V_ref, self.h - self.h_ref
        self.Phi = self.Phi_trim - self.kV * e_V - self.kVi * self.int_V
        gamma_cmd = math.asin(max(-0.5, min(0.5, (self.h_ref_dot - self.kh * e_h - self.khi * self.int_h) / self.V)))
        theta_cmd = self.theta_trim + gamma_cmd + self.kg * (gamma_cmd - self.gamma)
        # dQ'/d(delta_e) < 0 on this vehicle: a positive pitch error asks for more elevator.
        self.delta_e = self.delta_e_trim + self.kth * (self.theta - theta_cmd) + self.kq * self.Q
        self.int_V += e_V * step_size
        self.int_h += e_h * step_size
        return True
