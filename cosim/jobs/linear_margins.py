"""Margins of the LQR loop by linear analysis of the sampled-data loop: the cross-check of `margins`.

Near trim the LQR loop is linear. The plant is its linearization at trim with every state that
moves (the rigid states and both bending modes; the actuator states when their lags are on); the
flight computer is the LQR law as the FMU runs it: the commands from the sample at t_k, held over
the frame (zero-order hold), the error integrators advanced by forward Euler. One channel's loop
is broken by the same perturbation as in the plant FMU: a gain k on the command's deviation from
trim and a delay tau = m h + f (0 <= f < h) of its held command, which then switches inside the
frame at t_k + f. The loop is stable when the closed-loop matrix has every eigenvalue inside the
unit circle; each margin is where the spectral radius reaches 1, bisected to a fine tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from fmpy import read_model_description

from controller.lqr import COMMANDS, ERROR_STATES, RIGID_STATES, gain_name
from plant_fmu.trim import linearize, trim
from plant_fmu.variables import STATES

LAG_STATES = {"Phi": "Phi_act", "delta_e": "delta_e_act"}


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a 24-term Taylor series (numpy only; the matrices
    here are small and, once scaled, of norm below 1/2)."""
    norm = np.max(np.sum(np.abs(m), axis=1))
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0 else 0
    a = m / 2.0**s
    result = np.eye(len(m))
    term = np.eye(len(m))
    for k in range(1, 25):
        term = term @ a / k
        result = result + term
    for _ in range(s):
        result = result @ result
    return result


LQR_GAINS = tuple(gain_name(c, s) for c in COMMANDS for s in ERROR_STATES)  # what makes an FMU an LQR law


@dataclass
class SampledLoop:
    """The linear sampled-data LQR loop at one frame length h."""

    a: np.ndarray  # plant x' = A x + B u (deviations from trim), moving states only
    b: np.ndarray
    k: np.ndarray  # LQR gains, commands x ERROR_STATES
    h: float
    states: list[str]

    @classmethod
    def from_fmus(cls, plant_fmu, lqr_fmu, h: float, plant_parameters: dict | None = None,
                  lqr_parameters: dict | None = None) -> "SampledLoop":
        """The loop of the plant FMU's linearization at its trim and the LQR FMU's gains (baked in, or set)."""
        starts = {v.name: v.start for v in read_model_description(str(lqr_fmu)).modelVariables}
        starts.update(lqr_parameters or {})
        k = np.array([[float(starts[gain_name(c, s)]) for s in ERROR_STATES] for c in COMMANDS])
        point = trim(plant_fmu, parameters=plant_parameters)
        a, b = linearize(plant_fmu, point, plant_parameters)
        params = plant_parameters or {}
        frozen = {LAG_STATES[c] for c in COMMANDS if not params.get(f"tau_{c}", 0.0) > 0}
        keep = [i for i, s in enumerate(STATES) if s not in frozen]  # a frozen actuator state never moves
        return cls(a[np.ix_(keep, keep)], b[keep, :], k, h, [STATES[i] for i in keep])

    def _hold(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """exp(A t) and int_0^t exp(A s) ds B, from one matrix exponential."""
        n, m = self.b.shape
        big = np.zeros((n + m, n + m))
        big[:n, :n], big[:n, n:] = self.a * t, self.b * t
        e = expm(big)
        return e[:n, :n], e[:n, n:]

    def closed_loop(self, channel: str, gain: float = 1.0, delay: float = 0.0) -> np.ndarray:
        """The closed-loop matrix with one channel's command scaled by `gain` and delayed by `delay` seconds.

        State: plant x_k, integrators z_k (V and h errors), and the broken channel's last m + 1 commands.
        """
        n = len(self.states)
        j = COMMANDS.index(channel)
        m, f = divmod(delay, self.h)
        m = int(m)
        if self.h - f < 1e-12 * self.h:  # a delay a rounding error short of whole frames
            m, f = m + 1, 0.0
        phi, gamma = self._hold(self.h)
        # The broken channel over the frame: the older command until f, the newer one after it.
        phi_late, gamma_late = self._hold(self.h - f)
        _, gamma_early = self._hold(f)
        g_new = gamma_late[:, j]  # u_(k-m) acts over [t_k + f, t_k+1)
        g_old = phi_late @ gamma_early[:, j]  # u_(k-m-1) acts over [t_k, t_k + f)
        # The controller's error vector from (x, z): V, h, gamma, theta (deviations), Q, int_V, int_h.
        idx = [self.states.index(s) for s in RIGID_STATES]
        c = np.zeros((len(ERROR_STATES), n + 2))
        for row, col in enumerate(idx):
            c[row, col] = 1.0
        c[5, n], c[6, n + 1] = 1.0, 1.0
        u = -self.k @ c  # commands (deviations) from (x, z)
        depth = m + 1  # the broken channel's commands u_k ... u_(k-m) kept as states
        size = n + 2 + depth
        out = np.zeros((size, size))
        other = 1 - j
        # x_(k+1)
        out[:n, :n + 2] = phi @ np.eye(n, n + 2) + np.outer(gamma[:, other], u[other])
        if m == 0:
            out[:n, :n + 2] += gain * np.outer(g_new, u[j])  # u_k itself, this frame
            out[:n, n + 2] = gain * g_old  # u_(k-1): the stored last command
        else:
            out[:n, n + 2 + m - 1] += gain * g_new  # u_(k-m)
            out[:n, n + 2 + m] = gain * g_old if f > 0 else 0.0  # u_(k-m-1)
        # z_(k+1) = z_k + h (V, h errors at t_k)
        out[n, n] = out[n + 1, n + 1] = 1.0
        out[n, self.states.index("V")] = self.h
        out[n + 1, self.states.index("h")] = self.h
        # the command memory: slot 0 gets u_k, the others shift
        out[n + 2, :n + 2] = u[j]
        for i in range(1, depth):
            out[n + 2 + i, n + 2 + i - 1] = 1.0
        return out

    def radius(self, channel: str, gain: float = 1.0, delay: float = 0.0) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.closed_loop(channel, gain, delay)))))

    def stable(self, channel: str, gain: float = 1.0, delay: float = 0.0) -> bool:
        return self.radius(channel, gain, delay) < 1.0


def _boundary(stable, lo: float, hi: float, tol: float) -> float:
    """Bisect between a stable lo and an unstable hi."""
    while abs(hi - lo) > tol:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def linear_margins(loop: SampledLoop, channel: str, max_gain_db: float = 20.0, max_delay_ms: float = 500.0,
                   tol: float = 1e-3) -> dict[str, float | None]:
    """The upper and lower gain margins (dB) and the delay margin (ms) of one channel; None beyond the range.

    Scans the range on a grid (0.1 dB; 10 ms, where every point costs an eigenvalue problem of the
    delay's size) for the first unstable value, then bisects to `tol` (dB or ms).
    """
    if not loop.stable(channel):
        raise ValueError(f"the linear loop is unstable at nominal (spectral radius {loop.radius(channel):.6f})")
    out = {}
    for kind, top in (("gain_up", max_gain_db), ("gain_down", -max_gain_db), ("delay", max_delay_ms)):
        if kind == "delay":
            def ok(v: float) -> bool:
                return loop.stable(channel, 1.0, v / 1000.0)
        else:
            def ok(v: float) -> bool:
                return loop.stable(channel, 10.0 ** (v / 20.0), 0.0)
        points = max(2, int(abs(top) / (10.0 if kind == "delay" else 0.1)))
        grid = np.linspace(0.0, top, points + 1)[1:]
        previous, found = 0.0, None
        for v in grid:
            if not ok(float(v)):
                found = _boundary(ok, previous, float(v), tol)
                break
            previous = float(v)
        out[kind] = found
    return out


def agreement(cosim: dict, linear: dict) -> dict[str, float | None]:
    """Relative difference of each margin (co-simulated against linear), where both are within range."""
    out = {}
    for kind, lin in linear.items():
        m = cosim[kind]
        if m["margin"] is None:  # the co-simulated search ended on a trial that died
            out[kind] = None
        elif lin is None or m["beyond_range"]:
            out[kind] = None if (lin is None) == m["beyond_range"] else math.inf
        else:
            out[kind] = abs(m["margin"] - lin) / abs(lin)
    return out
