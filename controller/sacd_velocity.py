"""The SACD velocity subsystem: adaptive fuzzy law (14)-(15) and its single-weight critic (27)-(31).

Discrete time at the flight computer's frame: the command is computed from the
sample at t_k and held; the integrator and the critic weight then advance by
forward Euler, the leaky adaptive parameter phiV by its exact solution over the frame.
"""

from __future__ import annotations

import math

from . import critic
from .sacd_params import SacdParameters


def leaky(x: float, drive: float, leak: float, dt: float) -> float:
    """x after dt of x' = drive - leak x with the drive held (exact, so any frame is stable)."""
    decay = math.exp(-leak * dt)
    return x * decay + drive / leak * (1.0 - decay)


class VelocityLaw:
    """Phi = (Phi_s + Phi*) / b with Phi_s = -kV1 V~ - kV2 int V~ - 0.5 V~ phiV w'w + V_ref'."""

    def __init__(self, p: SacdParameters, basis: str, effectiveness: float):
        self.p, self.basis, self.b = p, basis, effectiveness
        self.int_V = 0.0
        self.phiV = p.phiV0
        self.AV = p.AV0
        self.Phi_s = self.Phi_opt = 0.0
        self._dt = math.nan  # the frame _decay belongs to

    def command(self, V: float, V_ref: float, V_ref_dot: float, wtw: float,
                preset_to: float | None = None) -> float:
        """Phi for this sample; with preset_to, first set the integrator so that Phi equals it (bumpless)."""
        p = self.p
        e = V - V_ref
        self._e, self._wtw = e, wtw
        self.Phi_opt, self._lam = critic.correction(self.basis, p.KV, p.rV, self.AV, e)
        rest = -p.kV1 * e - 0.5 * e * self.phiV * wtw + V_ref_dot
        if preset_to is not None:
            self.int_V = (rest + self.Phi_opt - self.b * preset_to) / p.kV2
        self.Phi_s = rest - p.kV2 * self.int_V
        return (self.Phi_s + self.Phi_opt) / self.b

    def advance(self, dt: float) -> None:
        """Integrate the law's states over the frame after `command`."""
        p, e = self.p, self._e
        rate_A = critic.weight_rate(p.alphaV, p.qV, p.rV, self.AV, e, self.Phi_opt, self._lam)
        self.int_V += e * dt
        if dt != self._dt:  # leaky(), inline with its decay kept for the frame
            self._dt, self._leak = dt, p.leak_V * p.kV1
            self._decay = math.exp(-self._leak * dt)
        d = self._decay
        self.phiV = self.phiV * d + 0.5 * p.lV * e * e * self._wtw / self._leak * (1.0 - d)
        self.AV += rate_A * dt

    def state(self) -> list[float]:
        return [self.int_V, self.phiV, self.AV]

    def set_state(self, s: list[float]) -> None:
        self.int_V, self.phiV, self.AV = (float(v) for v in s)
