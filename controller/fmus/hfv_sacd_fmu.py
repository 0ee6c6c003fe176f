"""SacdController.fmu: the SACD flight computer behind the controller contract (a thin pythonfmu wrapper)."""

import math

from pythonfmu import Integer, Real, String
from pythonfmu.enums import Fmi2Status

from controller import contract, fmu_support, sacd, sacd_params  # the builder bundles the laws under a unique name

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


class SacdController(fmu_support.ContractSlave):
    author = "hfv-cosim"
    description = ("Single-network adaptive critic (SACD) tracking controller of Bu and Qi (IEEE TFS 2022): "
                   "variant 'paper' (printed laws) or 'improved'")
    baked_file = "sacd_defaults.json"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        kinds = {float: Real, int: Integer, str: String}
        for name, kind, default, doc in sacd_params.parameter_fields():
            setattr(self, name, kind(self.baked.get(name, default)))
            self.register_variable(kinds[kind](name, description=doc, **fmu_support.PARAMETER))
        self.register_contract(INTERNALS)

    def exit_initialization_mode(self):
        values = {name: getattr(self, name) for name, *_ in sacd_params.parameter_fields()}
        try:
            self.law = sacd.SacdController(sacd_params.SacdParameters(**values))
        except ValueError as exc:
            self.log(str(exc), Fmi2Status.error)
            raise
        self.Phi, self.delta_e = self.Phi_trim, self.delta_e_trim  # bumpless: trim until the first sample
        self._publish()

    def _publish(self):
        v, a = self.law.velocity, self.law.altitude
        self.Phi_s, self.Phi_opt, self.delta_s, self.delta_opt = v.Phi_s, v.Phi_opt, a.delta_s, a.delta_opt
        self.AV, (self.AZ1, self.AZ2, self.AZ3) = v.AV, a.AZ
        self.phiV, self.phig, self.phiQ = v.phiV, a.phig, a.phiQ
        self.gamma_d, self.theta_d, self.Q_d = a.gamma_d, a.theta_d, a.Q_d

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
            phi, de = self.law.step(step_size, *meas)
        except (FloatingPointError, OverflowError, ValueError) as exc:
            self.log(f"t={current_time}: {exc}", Fmi2Status.discard)
            return False
        self.Phi, self.delta_e = phi, de
        # The commands are for [t, t+dt]; the internals show the state the next sample starts from,
        # except the command parts, which belong to this sample.
        self._publish()
        return True
