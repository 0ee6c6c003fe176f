"""LqrController.fmu: the LQR baseline behind the controller contract (a thin pythonfmu wrapper)."""

import math

from pythonfmu import Real
from pythonfmu.enums import Fmi2Status

from controller import fmu_support, lqr  # the builder bundles the laws under a unique name

MEASURED = ("V", "h", "gamma", "theta", "Q", "V_ref", "h_ref", "h_ref_dot")


class LqrController(fmu_support.ContractSlave):
    author = "hfv-cosim"
    description = ("LQR tracking controller with integral action on the V and h errors; gains designed "
                   "at build time on the plant FMU's linearization at trim")
    baked_file = "lqr_design.json"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, what in (("Phi_trim", "trim fuel equivalence ratio"),
                           ("delta_e_trim", "trim elevator deflection [rad]"),
                           ("theta_trim", "trim pitch angle = angle of attack [rad]")):
            setattr(self, name, float(self.baked.get(name, 0.0)))
            self.register_variable(Real(name, description=what, **fmu_support.PARAMETER))
        gains = self.baked.get("gains", {})
        for c in lqr.COMMANDS:
            for s in lqr.ERROR_STATES:
                name = lqr.gain_name(c, s)
                setattr(self, name, float(gains.get(name, 0.0)))
                self.register_variable(Real(name, description=f"gain from the {s} error to {c}",
                                            **fmu_support.PARAMETER))
        self.register_contract({"int_V": "integral of the V error", "int_h": "integral of the h error"})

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
        meas = [getattr(self, n) for n in MEASURED]
        bad = [n for n, v in zip(MEASURED, meas) if not math.isfinite(v)]
        if bad:
            self.log(f"non-finite input {', '.join(bad)} at t={current_time}", Fmi2Status.discard)
            return False
        self.Phi, self.delta_e = self.law.step(step_size, *meas)
        self.int_V, self.int_h = self.law.state()
        return True
