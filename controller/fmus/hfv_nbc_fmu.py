"""NbcController.fmu: the NBC baseline behind the controller contract (a thin pythonfmu wrapper).

Needs numpy in the host Python (its networks are vectors), as FMPy and libcosimpy hosts have.
"""

from controller import nbc, nbc_params  # the builder bundles the laws under a unique name
from controller.fmus import fmu_support  # bundled into that same package

INTERNALS = {
    "xi_V": "auxiliary error state of Phi (saturation compensation)",
    "xi_Q": "auxiliary error state of delta_e (saturation compensation)",
    "normW_V": "norm of the velocity network weights", "normW_g": "norm of the flight-path network weights",
    "normW_Q": "norm of the pitch-rate network weights", "gamma_d": "desired flight-path angle [rad]",
    "theta_d": "filtered pitch command [rad]", "Q_d": "filtered pitch-rate command [rad/s]",
}


class NbcController(fmu_support.ControllerSlave):
    author = "hfv-cosim"
    description = ("Neural back-stepping baseline (NBC, after Bu et al. 2016): RBF networks with full weight "
                   "vectors and auxiliary error compensation of saturated inputs")
    baked_file = "nbc_defaults.json"
    fields = staticmethod(nbc_params.nbc_parameter_fields)
    internals = INTERNALS

    def make_law(self, values):
        return nbc.NbcLaw(nbc_params.NbcParameters(**values))

    def publish(self):
        law = self.law
        self.xi_V, self.xi_Q = law.xi_V, law.xi_Q
        self.normW_V, self.normW_g, self.normW_Q = law.weight_norms()
        self.gamma_d, self.theta_d, self.Q_d = law.gamma_d, law.theta_d, law.Q_d
