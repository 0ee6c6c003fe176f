"""NbcController.fmu: the NBC baseline behind the controller contract (a thin pythonfmu wrapper).

Needs numpy in the host Python (its networks are vectors), as FMPy and libcosimpy hosts have.
"""

from controller import nbc, nbc_params  # the builder bundles the laws under a unique name
from controller.fmus import fmu_support  # bundled into that same package

# Read from the law when an importer asks (a weight norm costs a pass over its network).
INTERNALS = {
    "xi_V": ("auxiliary error state of Phi (saturation compensation)", lambda law: law.xi_V),
    "xi_Q": ("auxiliary error state of delta_e (saturation compensation)", lambda law: law.xi_Q),
    "normW_V": ("norm of the velocity network weights", lambda law: law.weight_norms()[0]),
    "normW_g": ("norm of the flight-path network weights", lambda law: law.weight_norms()[1]),
    "normW_Q": ("norm of the pitch-rate network weights", lambda law: law.weight_norms()[2]),
    "gamma_d": ("desired flight-path angle [rad]", lambda law: law.gamma_d),
    "theta_d": ("filtered pitch command [rad]", lambda law: law.theta_d),
    "Q_d": ("filtered pitch-rate command [rad/s]", lambda law: law.Q_d),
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

