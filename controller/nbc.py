"""The NBC baseline (docs/nbc.md): neural back-stepping with auxiliary error compensation.

SACD's subsystem split, back-stepping chain, gains, command filters, control
direction and bumpless start, with two differences:

- each unknown function (velocity, flight-path and pitch-rate steps) is a
  Gaussian RBF network W^T S(X) whose whole weight vector is adapted,
  W' = Gamma (S(X) e - sigma W), and the law cancels the estimate; no critic;
- auxiliary states xi' = -c xi + (u_applied - u) for Phi and delta_e, with u_applied
  the command clipped to the actuator limits, so that the laws see the
  compensated errors e - xi and do not wind up when an input saturates.

Discrete time as SACD: commands from the sample at t_k; integrators by forward
Euler, filters, auxiliary states and sigma-modified weights exactly over the frame.
"""

from __future__ import annotations

import math

import numpy as np

from .fuzzy import Axis
from .nbc_params import NbcParameters
from .rbf import GridRbf
from .sacd import FUZZY_INPUTS
from .sacd_altitude import desired_flight_path

SCALARS = ("int_V", "int_h", "int_g", "int_th", "int_Q", "theta_d", "Q_d", "gamma_f", "xi_V", "xi_Q")


class NbcLaw:
    """Both subsystems from a validated NbcParameters; `step` returns (Phi, delta_e)."""

    def __init__(self, params: NbcParameters):
        params.validate()
        self.p = params
        self.rbf = GridRbf([Axis(getattr(params, f"fz_{x}_low"), getattr(params, f"fz_{x}_high"),
                                 int(getattr(params, f"fz_{x}_n")), params.fz_width) for x in FUZZY_INPUTS])
        # One row per network (velocity, flight path, pitch rate): one product gives all three estimates.
        self.W = np.zeros((3, self.rbf.nodes))
        self._gamma = np.array([params.gamma_V, params.gamma_g, params.gamma_Q])
        self._sigma = np.array([params.sigma_V, params.sigma_g, params.sigma_Q])
        for name in SCALARS:
            setattr(self, name, 0.0)
        self.started = False
        self.gamma_d = self.theta_c = self.Q_c = 0.0
        self._dt = math.nan  # the frame the cached decays belong to
        self._norms = None  # (the weights they are of, the norms)

    def step(self, dt, V, h, gamma, theta, Q, V_ref, V_ref_dot, h_ref, h_ref_dot, h_ref_ddot):
        """Commands (Phi, delta_e) from the sample at the start of a frame of length dt."""
        p = self.p
        if not V > 0:
            raise ValueError(f"measured V = {V} ft/s: the laws need a positive velocity")
        first = not self.started
        preset = first and bool(p.bumpless)
        S = self.rbf.activations((V, h, gamma, theta, Q))
        est_V, est_g, est_Q = (self.W @ S).tolist()
        # Velocity: compensated error, network estimate cancelled.
        e_V = V - V_ref - self.xi_V
        rest = -p.kV1 * e_V - est_V + V_ref_dot
        if preset:
            self.int_V = (rest - p.Phi_trim) / p.kV2
        phi = rest - p.kV2 * self.int_V
        # Altitude: gamma_d, then gamma -> theta -> Q with the command filters.
        e_h, self.gamma_d, gd_dot, self.gamma_f = desired_flight_path(
            p, self.int_h, self.gamma_f, h, V, gamma, h_ref, h_ref_dot, h_ref_ddot, V_ref_dot, first)
        e_g = gamma - self.gamma_d
        rest = -p.kg1 * e_g - est_g + gd_dot
        if preset:
            self.int_g = (rest - theta) / p.kg2
        self.theta_c = rest - p.kg2 * self.int_g
        if first:
            self.theta_d = self.theta_c
        th_d_dot = (self.theta_c - self.theta_d) / p.tau_th
        e_th = theta - self.theta_d
        rest = -p.kth1 * e_th - e_g + th_d_dot
        if preset:
            self.int_th = (rest - Q) / p.kth2
        self.Q_c = rest - p.kth2 * self.int_th
        if first:
            self.Q_d = self.Q_c
        q_d_dot = (self.Q_c - self.Q_d) / p.tau_Q
        e_Q = Q - self.Q_d - self.xi_Q
        rest = -p.kQ1 * e_Q - est_Q - e_th + q_d_dot
        if preset:
            self.int_Q = (rest - p.delta_e_trim / p.delta_e_sign) / p.kQ2
        delta = p.delta_e_sign * (rest - p.kQ2 * self.int_Q)
        if not (math.isfinite(phi) and math.isfinite(delta)):
            raise FloatingPointError(f"NBC commands are not finite (Phi={phi}, delta_e={delta})")
        self.started = True
        self._advance(dt, S, e_V, e_h, e_g, e_th, e_Q, phi, delta)
        return phi, delta

    def _advance(self, dt, S, e_V, e_h, e_g, e_th, e_Q, phi, delta) -> None:
        p = self.p
        if dt != self._dt:  # the decays over a frame (leaky() inline), kept while the frame stays
            self._dt = dt
            self._decays = [(leak, math.exp(-leak * dt)) for leak in (1.0 / p.tau_th, 1.0 / p.tau_Q, 1.0 / p.tau_gd,
                                                                     p.c_aux)]
            decay = np.exp(-self._gamma * self._sigma * dt)
            self._w_decay, self._w_gain = decay[:, None], (1.0 - decay) / self._sigma
        (lth, dth), (lq, dq), (lgd, dgd), (la, da) = self._decays
        self.int_V += e_V * dt
        self.int_h += e_h * dt
        self.int_g += e_g * dt
        self.int_th += e_th * dt
        self.int_Q += e_Q * dt
        self.theta_d = self.theta_d * dth + self.theta_c / p.tau_th / lth * (1.0 - dth)
        self.Q_d = self.Q_d * dq + self.Q_c / p.tau_Q / lq * (1.0 - dq)
        if p.gamma_d_dot == "filter":
            self.gamma_f = self.gamma_f * dgd + self.gamma_d / p.tau_gd / lgd * (1.0 - dgd)
        if p.aux:
            phi_applied = min(max(phi, p.Phi_min), p.Phi_max)
            de_applied = min(max(delta, p.delta_e_min), p.delta_e_max)
            self.xi_V = self.xi_V * da + (phi_applied - phi) / la * (1.0 - da)
            self.xi_Q = self.xi_Q * da + (de_applied - delta) / p.delta_e_sign / la * (1.0 - da)
        # W' = Gamma (S e - sigma W) per network, exact over the frame with S e held.
        self._norms = None
        self.W *= self._w_decay
        self.W += np.outer(np.array([e_V, e_g, e_Q]) * self._w_gain, S)

    def weight_norms(self) -> tuple[float, float, float]:
        """||W|| of the velocity, flight-path and pitch-rate networks (computed once per weight update: a
        recorder reads the three one by one)."""
        if self._norms is None or self._norms[0] is not self.W:
            self._norms = (self.W, tuple(float(v) for v in np.linalg.norm(self.W, axis=1)))
        return self._norms[1]

    def state(self) -> list:
        return [float(self.started), *(getattr(self, n) for n in SCALARS), self.W.tolist()]

    def set_state(self, s: list) -> None:
        self.started = bool(s[0])
        for n, v in zip(SCALARS, s[1:1 + len(SCALARS)]):
            setattr(self, n, float(v))
        self.W = np.array(s[1 + len(SCALARS)], dtype=float)
