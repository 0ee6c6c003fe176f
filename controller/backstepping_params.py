"""The parameters SACD and the NBC baseline share: back-stepping gains, command filters, control
direction, bumpless start and the rule grid (docs/sacd.md, docs/nbc.md). Each law adds its own.

Every parameter is a dataclass field with its default and why; the FMU wrappers register
one FMU parameter per field, with the field's documentation as its description, so the
two cannot disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

GAMMA_D_DOT = ("analytic", "filter")


def p(default, doc: str, positive: bool = False, choices: tuple[str, ...] = ()):
    """A parameter field: its default, its documentation and what values it takes."""
    return field(default=default, metadata={"doc": doc, "positive": positive, "choices": choices})


@dataclass
class BacksteppingParameters:
    label = "back-stepping"  # names the law in error messages

    # Velocity subsystem, eq. (14); values as printed.
    kV1: float = p(10.0, "velocity error gain kV1 (14)", positive=True)
    kV2: float = p(5.5, "velocity error integral gain kV2 (14)", positive=True)
    # Altitude subsystem, eqs. (39)-(75).
    kh1: float = p(3.5, "altitude error gain kh1 (printed '35'; closed loop chooses the reading)", positive=True)
    kh2: float = p(1.5, "altitude error integral gain kh2", positive=True)
    kg1: float = p(1.9, "flight-path error gain kg1 (43)", positive=True)
    kg2: float = p(0.2, "flight-path error integral gain kg2 (43) (printed 'O.Q': 0.2 or 0.9)", positive=True)
    tau_th: float = p(0.2, "pitch command filter time constant tau_theta (45) [s]", positive=True)
    kth1: float = p(25.0, "pitch error gain ktheta1 (48) (printed '25')", positive=True)
    kth2: float = p(1.2, "pitch error integral gain ktheta2 (48)", positive=True)
    tau_Q: float = p(0.2, "pitch-rate command filter time constant tau_Q (49) [s]", positive=True)
    kQ1: float = p(45.0, "pitch-rate error gain kQ1 (52) (printed '45')", positive=True)
    kQ2: float = p(15.0, "pitch-rate error integral gain kQ2 (52) (printed '15')", positive=True)
    gamma_d_dot: str = p("analytic", "how gamma_d' is obtained: analytic (from h' = V sin(gamma) and the reference "
                                     "derivatives, V' taken as V_ref') or filter (first-order command filter)",
                         choices=GAMMA_D_DOT)
    tau_gd: float = p(0.05, "time constant of the gamma_d' filter when gamma_d_dot = filter [s]", positive=True)
    # Control direction.
    delta_e_sign: float = p(-1.0, "sign of dQ'/d(delta_e) (the paper assumes +1; the plant has -1.5 1/s2)")
    # Bumpless start: the first commands equal the trim inputs.
    bumpless: int = p(1, "1: preset the integrators at the first sample so that the first commands are the trim "
                         "inputs and theta_c = theta, Q_c = Q; 0: every integrator starts at 0, as printed")
    Phi_trim: float = p(0.268, "trim fuel equivalence ratio (the first Phi command)")
    delta_e_trim: float = p(0.2189, "trim elevator deflection [rad] (the first delta_e command)")
    # Fuzzy rule base (grid of Gaussian memberships over the flight envelope), eq. (8).
    fz_V_low: float = p(7000.0, "fuzzy axis V: lowest centre [ft/s]")
    fz_V_high: float = p(9000.0, "fuzzy axis V: highest centre [ft/s]")
    fz_V_n: int = p(3, "fuzzy axis V: number of membership functions")
    fz_h_low: float = p(80000.0, "fuzzy axis h: lowest centre [ft]")
    fz_h_high: float = p(90000.0, "fuzzy axis h: highest centre [ft]")
    fz_h_n: int = p(3, "fuzzy axis h: number of membership functions")
    fz_gamma_low: float = p(-0.05, "fuzzy axis gamma: lowest centre [rad]")
    fz_gamma_high: float = p(0.05, "fuzzy axis gamma: highest centre [rad]")
    fz_gamma_n: int = p(3, "fuzzy axis gamma: number of membership functions")
    fz_theta_low: float = p(-0.05, "fuzzy axis theta: lowest centre [rad]")
    fz_theta_high: float = p(0.1, "fuzzy axis theta: highest centre [rad]")
    fz_theta_n: int = p(3, "fuzzy axis theta: number of membership functions")
    fz_Q_low: float = p(-0.1, "fuzzy axis Q: lowest centre [rad/s]")
    fz_Q_high: float = p(0.1, "fuzzy axis Q: highest centre [rad/s]")
    fz_Q_n: int = p(3, "fuzzy axis Q: number of membership functions")
    fz_width: float = p(1.0, "fuzzy membership standard deviation as a fraction of the centre spacing",
                        positive=True)

    def validate(self) -> None:
        """Refuse what the laws cannot run with; the message names the parameter."""
        for f in fields(self):
            value = getattr(self, f.name)
            choices = f.metadata.get("choices")
            if choices:
                if value not in choices:
                    raise ValueError(f"{self.label} parameter {f.name} = {value!r} is not one of "
                                     f"{', '.join(choices)}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{self.label} parameter {f.name} = {value!r} is not a finite number")
            if f.metadata.get("positive") and value <= 0:
                raise ValueError(f"{self.label} parameter {f.name} = {value} must be positive")
        if self.delta_e_sign not in (-1.0, 1.0):
            raise ValueError(f"{self.label} parameter delta_e_sign = {self.delta_e_sign} must be -1 or +1")
        if self.bumpless not in (0, 1):
            raise ValueError(f"{self.label} parameter bumpless = {self.bumpless} must be 0 or 1")
        for axis in ("V", "h", "gamma", "theta", "Q"):
            if getattr(self, f"fz_{axis}_n") < 1:
                raise ValueError(f"{self.label} parameter fz_{axis}_n must be at least 1")


def field_rows(cls) -> list[tuple]:
    """(name, type, default, description) of every parameter of a parameter class, in declaration order."""
    rows = []
    for f in fields(cls):
        kind = f.type if isinstance(f.type, type) else {"float": float, "int": int, "str": str}[f.type]
        rows.append((f.name, kind, f.default, f.metadata["doc"]))
    return rows
