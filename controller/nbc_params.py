"""Every parameter of the NBC baseline (docs/nbc.md), with its default and why: the one list.

The back-stepping gains, filters, control direction, rule grid and start-up are the ones
SACD has (the comparison differs only in the approximator, the optimal part and the
saturation compensation): both inherit them from `BacksteppingParameters`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .backstepping_params import BacksteppingParameters, field_rows, p


@dataclass
class NbcParameters(BacksteppingParameters):
    label = "NBC"

    gamma_V: float = p(0.05, "adaptation gain Gamma of the velocity network W_V' = Gamma (S e - sigma W)",
                       positive=True)
    gamma_g: float = p(0.005, "adaptation gain Gamma of the flight-path network (0.05 lets the h~ oscillation "
                              "grow until the plant leaves its envelope at t = 44 s)", positive=True)
    gamma_Q: float = p(0.05, "adaptation gain Gamma of the pitch-rate network", positive=True)
    sigma_V: float = p(0.5, "sigma-modification of the velocity network", positive=True)
    sigma_g: float = p(0.5, "sigma-modification of the flight-path network", positive=True)
    sigma_Q: float = p(0.5, "sigma-modification of the pitch-rate network", positive=True)
    c_aux: float = p(2.0, "decay rate c of the auxiliary error states xi' = -c xi + (u_applied - u) [1/s]",
                     positive=True)
    aux: int = p(1, "1: auxiliary error compensation of saturated inputs; 0: off")
    Phi_min: float = p(0.05, "lower limit of Phi the compensation assumes (the plant's Phi_min)")
    Phi_max: float = p(1.5, "upper limit of Phi the compensation assumes (the plant's Phi_max)")
    delta_e_min: float = p(-0.5235987755982988, "lower elevator limit the compensation assumes [rad]")
    delta_e_max: float = p(0.5235987755982988, "upper elevator limit the compensation assumes [rad]")

    def validate(self) -> None:
        super().validate()
        if self.aux not in (0, 1):
            raise ValueError(f"NBC parameter aux = {self.aux} must be 0 or 1")
        if not (self.Phi_min < self.Phi_max and self.delta_e_min < self.delta_e_max):
            raise ValueError("NBC parameters: the actuator limits need min < max")
        for name in ("Phi_min", "Phi_max", "delta_e_min", "delta_e_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"NBC parameter {name} is not finite")


def nbc_parameter_fields():
    """(name, type, default, description) of every NBC parameter, in declaration order."""
    return field_rows(NbcParameters)
