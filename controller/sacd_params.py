"""Every parameter of the SACD flight computer, with its default and why: the one list (docs/sacd.md).

The shared back-stepping part is `BacksteppingParameters`; here are the critics, the
fuzzy adaptive parameters, the variants and the effectiveness scaling.
"""

from __future__ import annotations

from dataclasses import dataclass

from .backstepping_params import GAMMA_D_DOT, BacksteppingParameters, field_rows, p

VARIANTS = ("paper", "improved")
__all__ = ["GAMMA_D_DOT", "VARIANTS", "SacdParameters", "parameter_fields"]


@dataclass
class SacdParameters(BacksteppingParameters):
    label = "SACD"

    variant: str = p("paper", "paper: the printed laws with the control-direction and bumpless-start fixes only; "
                              "improved: also sign-correct critics and control-effectiveness scaling",
                     choices=VARIANTS)
    # Velocity subsystem, eqs. (14), (15), (27)-(31); values as printed.
    lV: float = p(0.05, "adaptation gain lV of phiV (15)", positive=True)
    leak_V: float = p(2.0, "leakage of phiV as a multiple of kV1 (printed: 2 kV1) (15)", positive=True)
    qV: float = p(5.0, "critic state weight qV (31)", positive=True)
    rV: float = p(1.0, "critic command weight rV (29), (31)", positive=True)
    KV: float = p(0.2, "critic basis gain KV (27) (printed '02', read 0.2)", positive=True)
    alphaV: float = p(0.5, "critic learning rate alphaV (31)", positive=True)
    AV0: float = p(1.0, "initial critic weight AV(0) (not printed; 0 would never move)")
    phiV0: float = p(0.0, "initial adaptive parameter phiV(0)")
    # Altitude subsystem, eqs. (39)-(75).
    lg: float = p(0.05, "adaptation gain lg of phig (44)", positive=True)
    leak_g: float = p(2.0, "leakage of phig as a multiple of kg1 (44)", positive=True)
    lQ: float = p(0.05, "adaptation gain lQ of phiQ (53)", positive=True)
    leak_Q: float = p(2.0, "leakage of phiQ as a multiple of kQ1 (53)", positive=True)
    KZ1: float = p(0.2, "critic basis gain KZ for e_gamma (71)", positive=True)
    KZ2: float = p(0.2, "critic basis gain KZ for e_theta (71)", positive=True)
    KZ3: float = p(0.2, "critic basis gain KZ for e_Q (71)", positive=True)
    qh1: float = p(5.0, "critic state weight qh for e_gamma (75)", positive=True)
    qh2: float = p(5.0, "critic state weight qh for e_theta (75)", positive=True)
    qh3: float = p(5.0, "critic state weight qh for e_Q (75)", positive=True)
    rh1: float = p(1.0, "critic command weight rh for theta* (73)", positive=True)
    rh2: float = p(1.0, "critic command weight rh for Q* (73)", positive=True)
    rh3: float = p(1.0, "critic command weight rh for delta* (73)", positive=True)
    alphaZ: float = p(0.5, "altitude critic learning rate alphaZ (75) (not printed: alphaV)", positive=True)
    AZ1_0: float = p(1.0, "initial critic weight AZ1(0)")
    AZ2_0: float = p(1.0, "initial critic weight AZ2(0)")
    AZ3_0: float = p(1.0, "initial critic weight AZ3(0)")
    # Control directions and effectiveness.
    b_V: float = p(24.7, "improved only: dV'/dPhi of the plant at trim [ft/s2]")
    b_g: float = p(1.0, "improved only: scaling of the flight-path step (1 = as printed; the plant's "
                        "dgamma'/dtheta = 0.0697 1/s makes that loop 14 times faster and diverges)")
    b_Q: float = p(-1.526, "improved only: dQ'/d(delta_e) of the plant at trim [1/s2]")

    def validate(self) -> None:
        super().validate()
        for name in ("b_V", "b_g", "b_Q"):
            if getattr(self, name) == 0:
                raise ValueError(f"SACD parameter {name} must not be zero")


def parameter_fields():
    """(name, type, default, description) of every SACD parameter, in declaration order."""
    return field_rows(SacdParameters)
