"""NbcController.fmu: the NBC baseline behind the controller contract (a thin pythonfmu wrapper).

Needs numpy in the host Python (its networks are vectors), as FMPy and libcosimpy hosts have.
"""

import math

from pythonfmu import Integer, Real, String
from pythonfmu.enums import Fmi2Status

from controller import contract, fmu_support, nbc, nbc_params  # the builder bundles the laws under a unique name

INTERNALS = {
    "xi_V": "auxiliary error state of Phi (saturation compensation)",
    "xi_Q": "auxiliary error state of delta_e (saturation compensation)",
    "normW_V": "norm of the velocity network weights", "normW_g": "norm of the flight-path network weights",
    "normW_Q": "norm of the pitch-rate network weights", "gamma_d": "desired flight-path angle [rad]",
    "theta_d": "filtered pitch command [rad]", "Q_d": "filtered pitch-rate command [rad/s]",
}


class NbcController(fmu_support.ContractSlave):
    author = "hfv-cosim"
    description = ("Neural back-stepping baseline (NBC, after Bu et al. 2016): RBF networks with full weight "
                   "vectors and auxiliary error compensation of saturated inputs")
    baked_file = "nbc_defaults.json"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        kinds = {float: Real, int: Integer, str: String}
        for name, kind, default, doc in nbc_params.nbc_parameter_fields():
            setattr(self, name, kind(self.baked.get(name, default)))
            self.register_variable(kinds[kind](name, description=doc, **fmu_support.PARAMETER))
        self.register_contract(INTERNALS)

    def exit_initialization_mode(self):
        values = {name: getattr(self, name) for name, *_ in nbc_params.nbc_parameter_fields()}
        try:
            self.law = nbc.NbcController(nbc_params.NbcParameters(**values))
        except ValueError as exc:
            self.log(str(exc).replace("SACD parameter", "NBC parameter"), Fmi2Status.error)
            raise
        self.Phi, self.delta_e = self.Phi_trim, self.delta_e_trim  # bumpless: trim until the first sample

    def do_step(self, current_time, step_size):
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
        law = self.law
        self.xi_V, self.xi_Q = law.xi_V, law.xi_Q
        self.normW_V, self.normW_g, self.normW_Q = law.weight_norms()
        self.gamma_d, self.theta_d, self.Q_d = law.gamma_d, law.theta_d, law.Q_d
        return True
