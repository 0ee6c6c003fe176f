"""The SACD flight computer of Bu and Qi (2022): velocity and altitude laws on one fuzzy basis.

`SacdLaw.step(dt, measurement and reference)` returns (Phi, delta_e) for
the sample at the start of the frame and advances every state over the frame.
The first step starts bumplessly: the commands equal the trim inputs.
"""

from __future__ import annotations

import math

from .fuzzy import Axis, GridRuleBase
from .sacd_altitude import AltitudeLaw
from .sacd_params import SacdParameters
from .sacd_velocity import VelocityLaw

FUZZY_INPUTS = ("V", "h", "gamma", "theta", "Q")


class SacdLaw:
    """Both subsystems of one variant, from a validated SacdParameters."""

    def __init__(self, params: SacdParameters):
        params.validate()
        self.p = params
        improved = params.variant == "improved"
        basis = "tanh2" if improved else "tanh"
        self.rules = GridRuleBase([Axis(getattr(params, f"fz_{x}_low"), getattr(params, f"fz_{x}_high"),
                                        int(getattr(params, f"fz_{x}_n")), params.fz_width) for x in FUZZY_INPUTS])
        self.velocity = VelocityLaw(params, basis, params.b_V if improved else 1.0)
        self.altitude = AltitudeLaw(params, basis, params.b_g if improved else 1.0,
                                    params.b_Q if improved else params.delta_e_sign)
        self.started = False
        self.wtw = 0.0

    def step(self, dt: float, V, h, gamma, theta, Q, V_ref, V_ref_dot, h_ref, h_ref_dot, h_ref_ddot):
        """Commands (Phi, delta_e) from the sample at the start of a frame of length dt."""
        if not V > 0:
            raise ValueError(f"measured V = {V} ft/s: the laws need a positive velocity")
        first = not self.started
        preset = first and bool(self.p.bumpless)
        self.wtw = w = self.rules.wtw((V, h, gamma, theta, Q))
        phi = self.velocity.command(V, V_ref, V_ref_dot, w, self.p.Phi_trim if preset else None)
        de = self.altitude.command(h, V, gamma, theta, Q, h_ref, h_ref_dot, h_ref_ddot, V_ref_dot, w,
                                   self.p.delta_e_trim if preset else None, first=first)
        if not (math.isfinite(phi) and math.isfinite(de)):
            raise FloatingPointError(f"SACD commands are not finite (Phi={phi}, delta_e={de})")
        self.started = True
        self.velocity.advance(dt)
        self.altitude.advance(dt)
        return phi, de

    def state(self) -> list[float]:
        return [float(self.started), *self.velocity.state(), *self.altitude.state()]

    def set_state(self, s: list[float]) -> None:
        self.started = bool(s[0])
        self.velocity.set_state(s[1:4])
        self.altitude.set_state(s[4:])
