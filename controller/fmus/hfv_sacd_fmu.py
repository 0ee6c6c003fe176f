"""SacdController.fmu: the SACD flight computer behind the controller contract (a thin pythonfmu wrapper)."""

from controller import sacd, sacd_params  # the builder bundles the laws under a unique name
from controller.fmus import fmu_support  # bundled into that same package

INTERNALS = {
    "Phi_s": "main part of the Phi command, before the effectiveness scaling",
    "Phi_opt": "critic (optimal) part of the Phi command, before the effectiveness scaling",
    "delta_s": "main part of the elevator command, before the effectiveness scaling",
    "delta_opt": "critic (optimal) part of the elevator command, before the effectiveness scaling",
    "AV": "velocity critic weight", "AZ1": "altitude critic weight (e_gamma)",
    "AZ2": "altitude critic weight (e_theta)", "AZ3": "altitude critic weight (e_Q)",
    "phiV": "adaptive parameter of the velocity law", "phig": "adaptive parameter of the flight-path step",
    "phiQ": "adaptive parameter of the pitch-rate step", "gamma_d": "desired flight-path angle [rad]",
    "theta_d": "filtered pitch command [rad]", "Q_d": "filtered pitch-rate command [rad/s]",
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

    def publish(self):
        # The command parts belong to the sample just taken; the states are those the next sample starts from.
        v, a = self.law.velocity, self.law.altitude
        self.Phi_s, self.Phi_opt, self.delta_s, self.delta_opt = v.Phi_s, v.Phi_opt, a.delta_s, a.delta_opt
        self.AV, (self.AZ1, self.AZ2, self.AZ3) = v.AV, a.AZ
        self.phiV, self.phig, self.phiQ = v.phiV, a.phig, a.phiQ
        self.gamma_d, self.theta_d, self.Q_d = a.gamma_d, a.theta_d, a.Q_d
