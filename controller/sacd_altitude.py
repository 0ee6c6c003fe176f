"""The SACD altitude subsystem: back-stepping gamma -> theta -> Q with command filters and a critic.

gamma_d from the altitude error (39), then the flight-path (43)-(45), pitch
(46)-(49) and pitch-rate (50)-(53) steps, each virtual control plus its
critic correction (71)-(75) passed through a first-order command filter. The
elevator command is (delta_s + delta*) / b. Discrete time as in the velocity law;
the command filters advance by their exact solution over the frame.
"""

from __future__ import annotations

import math

from . import critic
from .sacd_params import SacdParameters
from .sacd_velocity import leaky


def desired_flight_path(p: SacdParameters, int_h: float, gamma_f: float, h, V, gamma, h_ref, h_ref_dot,
                        h_ref_ddot, V_ref_dot, first: bool):
    """(e_h, gamma_d, gamma_d', gamma_f): the flight path the altitude error asks for (39) and its rate.

    gamma_f is the state of the gamma_d' filter (gamma_d_dot = filter); it starts at gamma_d.
    """
    e_h = h - h_ref
    u = (-p.kh1 * e_h - p.kh2 * int_h + h_ref_dot) / V
    u = max(-0.999, min(0.999, u))  # arcsin's domain; |gamma_d| < 87 deg
    gamma_d = math.asin(u)
    if p.gamma_d_dot == "analytic":
        du = (-p.kh1 * (V * math.sin(gamma) - h_ref_dot) - p.kh2 * e_h + h_ref_ddot) / V - u * V_ref_dot / V
        return e_h, gamma_d, du / math.sqrt(1.0 - u * u), gamma_f
    if first:
        gamma_f = gamma_d
    return e_h, gamma_d, (gamma_d - gamma_f) / p.tau_gd, gamma_f


class AltitudeLaw:
    """delta_e from h, gamma, theta, Q and the altitude reference."""

    def __init__(self, p: SacdParameters, basis: str, b_gamma: float, b_Q: float):
        self.p, self.basis, self.b_g, self.b_Q = p, basis, b_gamma, b_Q
        self.int_h = self.int_g = self.int_th = self.int_Q = 0.0
        self.phig = self.phiQ = 0.0
        self.theta_d = self.Q_d = 0.0
        self.gamma_f = 0.0  # the gamma_d filter state (gamma_d_dot = filter)
        self.AZ = [p.AZ1_0, p.AZ2_0, p.AZ3_0]
        self.gamma_d = self.theta_c = self.Q_c = 0.0
        self.delta_s = self.delta_opt = 0.0
        self.U = [0.0, 0.0, 0.0]
        self.Z = [0.0, 0.0, 0.0]
        self.lam = [0.0, 0.0, 0.0]
        self._dt = math.nan  # the frame _decays belong to

    def _gamma_d(self, h, V, gamma, h_ref, h_ref_dot, h_ref_ddot, V_ref_dot, first: bool):
        e_h, gamma_d, gamma_d_dot, self.gamma_f = desired_flight_path(
            self.p, self.int_h, self.gamma_f, h, V, gamma, h_ref, h_ref_dot, h_ref_ddot, V_ref_dot, first)
        return e_h, gamma_d, gamma_d_dot

    def command(self, h, V, gamma, theta, Q, h_ref, h_ref_dot, h_ref_ddot, V_ref_dot, wtw,
                preset_to: float | None = None, first: bool | None = None) -> float:
        """delta_e for this sample.

        On the first sample the command filters start at their commands (45), (49); with preset_to
        the integrators are also preset so that theta_c = theta, Q_c = Q and delta_e = preset_to.
        """
        p = self.p
        first = preset_to is not None if first is None else first
        preset = preset_to is not None
        self._e_h, self.gamma_d, gd_dot = self._gamma_d(h, V, gamma, h_ref, h_ref_dot, h_ref_ddot, V_ref_dot, first)
        self._wtw = wtw
        # Step 1: flight-path angle -> theta_c.
        e_g = gamma - self.gamma_d
        th_opt, lam1 = critic.correction(self.basis, p.KZ1, p.rh1, self.AZ[0], e_g)
        rest = -p.kg1 * e_g - 0.5 * e_g * self.phig * wtw + gd_dot
        if preset:  # theta_c(0) = theta(0): the pitch loop starts without error
            self.int_g = (rest + th_opt - self.b_g * theta) / p.kg2
        self.theta_c = (rest - p.kg2 * self.int_g + th_opt) / self.b_g
        if first:
            self.theta_d = self.theta_c
        th_d_dot = (self.theta_c - self.theta_d) / p.tau_th
        # Step 2: pitch angle -> Q_c.
        e_th = theta - self.theta_d
        q_opt, lam2 = critic.correction(self.basis, p.KZ2, p.rh2, self.AZ[1], e_th)
        rest = -p.kth1 * e_th - e_g + th_d_dot
        if preset:  # Q_c(0) = Q(0)
            self.int_th = (rest + q_opt - Q) / p.kth2
        self.Q_c = rest - p.kth2 * self.int_th + q_opt
        if first:
            self.Q_d = self.Q_c
        q_d_dot = (self.Q_c - self.Q_d) / p.tau_Q
        # Step 3: pitch rate -> delta_e.
        e_Q = Q - self.Q_d
        d_opt, lam3 = critic.correction(self.basis, p.KZ3, p.rh3, self.AZ[2], e_Q)
        rest = -p.kQ1 * e_Q - 0.5 * e_Q * self.phiQ * wtw - e_th + q_d_dot
        if preset:
            self.int_Q = (rest + d_opt - self.b_Q * preset_to) / p.kQ2
        self.delta_s = rest - p.kQ2 * self.int_Q
        self.delta_opt = d_opt
        self.Z, self.U, self.lam = [e_g, e_th, e_Q], [th_opt, q_opt, d_opt], [lam1, lam2, lam3]
        return (self.delta_s + d_opt) / self.b_Q

    def advance(self, dt: float) -> None:
        """Integrate the law's states over the frame after `command`."""
        p = self.p
        e_g, e_th, e_Q = self.Z
        rates = critic.weight_rates(p.alphaZ, [p.qh1, p.qh2, p.qh3], [p.rh1, p.rh2, p.rh3], self.AZ,
                                    self.Z, self.U, self.lam)
        self.int_h += self._e_h * dt
        self.int_g += e_g * dt
        self.int_th += e_th * dt
        self.int_Q += e_Q * dt
        if dt != self._dt:  # the five decays over a frame, leaky() inline (the frame rarely changes)
            self._dt = dt
            self._decays = [(leak, math.exp(-leak * dt)) for leak in
                            (p.leak_g * p.kg1, p.leak_Q * p.kQ1, 1.0 / p.tau_th, 1.0 / p.tau_Q, 1.0 / p.tau_gd)]
        (lg, dg), (lq, dq), (lth, dth), (lqd, dqd), (lgd, dgd) = self._decays
        self.phig = self.phig * dg + 0.5 * p.lg * e_g * e_g * self._wtw / lg * (1.0 - dg)
        self.phiQ = self.phiQ * dq + 0.5 * p.lQ * e_Q * e_Q * self._wtw / lq * (1.0 - dq)
        self.theta_d = self.theta_d * dth + self.theta_c / p.tau_th / lth * (1.0 - dth)
        self.Q_d = self.Q_d * dqd + self.Q_c / p.tau_Q / lqd * (1.0 - dqd)
        if p.gamma_d_dot == "filter":
            self.gamma_f = self.gamma_f * dgd + self.gamma_d / p.tau_gd / lgd * (1.0 - dgd)
        a1, a2, a3 = self.AZ
        r1, r2, r3 = rates
        self.AZ = [a1 + r1 * dt, a2 + r2 * dt, a3 + r3 * dt]

    _STATE = ("int_h", "int_g", "int_th", "int_Q", "phig", "phiQ", "theta_d", "Q_d", "gamma_f")

    def state(self) -> list[float]:
        return [getattr(self, n) for n in self._STATE] + list(self.AZ)

    def set_state(self, s: list[float]) -> None:
        for n, v in zip(self._STATE, s):
            setattr(self, n, float(v))
        self.AZ = [float(v) for v in s[len(self._STATE):]]
