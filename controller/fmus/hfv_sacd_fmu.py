"""SacdController.fmu: the SACD flight computer behind the controller contract (a thin pythonfmu wrapper)."""

from controller import sacd, sacd_params  # the builder bundles the laws under a unique name
from controller.fmus import fmu_support  # bundled into that same package

# Read from the law when an importer asks. The command parts belong to the sample just taken;
# the states are those the next sample starts from.
INTERNALS = {
    "Phi_s": ("main part of the Phi command, before the effectiveness scaling", lambda law: law.velocity.Phi_s),
    "Phi_opt": ("critic (optimal) part of the Phi command, before the effectiveness scaling",
                lambda law: law.velocity.Phi_opt),
    "delta_s": ("main part of the elevator command, before the effectiveness scaling",
                lambda law: law.altitude.delta_s),
    "delta_opt": ("critic (optimal) part of the elevator command, before the effectiveness scaling",
                  lambda law: law.altitude.delta_opt),
    "AV": ("velocity critic weight", lambda law: law.velocity.AV),
    "AZ1": ("altitude critic weight (e_gamma)", lambda law: law.altitude.AZ[0]),
    "AZ2": ("altitude critic weight (e_theta)", lambda law: law.altitude.AZ[1]),
    "AZ3": ("altitude critic weight (e_Q)", lambda law: law.altitude.AZ[2]),
    "phiV": ("adaptive parameter of the velocity law", lambda law: law.velocity.phiV),
    "phig": ("adaptive parameter of the flight-path step", lambda law: law.altitude.phig),
    "phiQ": ("adaptive parameter of the pitch-rate step", lambda law: law.altitude.phiQ),
    "gamma_d": ("desired flight-path angle [rad]", lambda law: law.altitude.gamma_d),
    "theta_d": ("filtered pitch command [rad]", lambda law: law.altitude.theta_d),
    "Q_d": ("filtered pitch-rate command [rad/s]", lambda law: law.altitude.Q_d),
}


class SacdController(fmu_support.ControllerSlave):
    author = "hfv-cosim"
    description = ("Single-network adaptive critic (SACD) tracking controller of Bu and Qi (IEEE TFS 2022): "
                   "variant 'paper' (printed laws) or 'improved'")
    baked_file = "sacd_defaults.json"
    fields = staticmethod(sacd_params.parameter_fields)
    internals = INTERNALS

    def make_law(self, values):
        return sacd.SacdLaw(sacd_params.SacdParameters(**values))

