"""A linear-quadratic tracking controller with integral action: the project's baseline.

Designed on the rigid-body part (V, h, gamma, theta, Q) of the plant's
linearization at trim, augmented with the integrals of the V and h errors.
Continuous-time LQR gains, applied at the flight computer's frame with the
integrators advanced by forward Euler. Plain Python floats in the law, numpy
only in the design: no FMI here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ERROR_STATES = ("V", "h", "gamma", "theta", "Q", "int_V", "int_h")
COMMANDS = ("Phi", "delta_e")
RIGID_STATES = ("V", "h", "gamma", "theta", "Q")

# Bryson-style weights: the error that should cost as much as one unit of command.
DEFAULT_STATE_SCALE = {"V": 1.0, "h": 1.0, "gamma": 0.01, "theta": 0.02, "Q": 0.05,
                       "int_V": 1.0, "int_h": 1.0}
DEFAULT_COMMAND_SCALE = {"Phi": 0.1, "delta_e": 0.1}


def gain_name(command: str, state: str) -> str:
    """The FMU parameter name of one gain: K_<command>_<state>."""
    return f"K_{command}_{state}"


TRIM_PARAMETERS = (("Phi_trim", "trim fuel equivalence ratio"),
                   ("delta_e_trim", "trim elevator deflection [rad]"),
                   ("theta_trim", "trim pitch angle = angle of attack [rad]"))
LAW_INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "h_ref", "h_ref_dot")


def parameter_fields() -> list[tuple]:
    """(name, type, default, description) of every LQR parameter: the trim inputs, then the gains."""
    rows = [(name, float, 0.0, what) for name, what in TRIM_PARAMETERS]
    rows += [(gain_name(c, s), float, 0.0, f"gain from the {s} error to {c}") for c in COMMANDS for s in ERROR_STATES]
    return rows


def care(a, b, q, r):
    """Stabilizing solution P of A'P + PA - PBR^-1B'P + Q = 0 (Hamiltonian eigenvectors)."""
    import numpy as np  # the design alone needs numpy; the law runs in hosts without it

    a, b, q, r = (np.asarray(m, dtype=float) for m in (a, b, q, r))
    n = a.shape[0]
    rinv_bt = np.linalg.solve(r, b.T)
    h = np.block([[a, -b @ rinv_bt], [-q, -a.T]])
    w, v = np.linalg.eig(h)
    stable = v[:, w.real < 0]
    if stable.shape[1] != n:
        raise ValueError("Riccati equation: the Hamiltonian has eigenvalues on the imaginary axis "
                         "(is the system stabilizable and detectable?)")
    p = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return (p + p.T) / 2


def design(a_full, b_full, state_names, state_scale=None, command_scale=None) -> dict[str, float]:
    """LQR gains {K_<command>_<state>} on the rigid states of a linearization, with integral action.

    a_full, b_full: x' = A x + B u of the plant in the order `state_names`, u = (Phi, delta_e).
    """
    import numpy as np  # the design alone needs numpy; the law runs in hosts without it

    sx = {**DEFAULT_STATE_SCALE, **(state_scale or {})}
    su = {**DEFAULT_COMMAND_SCALE, **(command_scale or {})}
    idx = [list(state_names).index(s) for s in RIGID_STATES]
    a_r = np.asarray(a_full)[np.ix_(idx, idx)]
    b_r = np.asarray(b_full)[idx, :]
    n = len(RIGID_STATES)
    a = np.zeros((n + 2, n + 2))
    a[:n, :n] = a_r
    a[n, RIGID_STATES.index("V")] = 1.0
    a[n + 1, RIGID_STATES.index("h")] = 1.0
    b = np.vstack([b_r, np.zeros((2, 2))])
    q = np.diag([1.0 / sx[s] ** 2 for s in ERROR_STATES])
    r = np.diag([1.0 / su[c] ** 2 for c in COMMANDS])
    p = care(a, b, q, r)
    k = np.linalg.solve(r, b.T @ p)
    return {gain_name(c, s): float(k[i, j]) for i, c in enumerate(COMMANDS) for j, s in enumerate(ERROR_STATES)}


@dataclass
class LqrLaw:
    """u = u_trim - K [V~, h~, gamma - gamma_ref, theta - theta_ref, Q, int V~, int h~].

    gamma_ref = asin(h_ref'/V_ref) and theta_ref = theta_trim + gamma_ref: the flight
    path that the reference altitude asks for, at the trim angle of attack.
    """

    gains: dict[str, float]
    Phi_trim: float
    delta_e_trim: float
    theta_trim: float

    def __post_init__(self) -> None:
        missing = [gain_name(c, s) for c in COMMANDS for s in ERROR_STATES
                   if gain_name(c, s) not in self.gains]
        if missing:
            raise ValueError(f"LQR gains missing: {', '.join(missing)}")
        for name, value in [*self.gains.items(), ("Phi_trim", self.Phi_trim),
                            ("delta_e_trim", self.delta_e_trim), ("theta_trim", self.theta_trim)]:
            if not math.isfinite(value):
                raise ValueError(f"LQR parameter {name} = {value} is not finite")
        self._k = [[self.gains[gain_name(c, s)] for s in ERROR_STATES] for c in COMMANDS]
        self.int_V = 0.0
        self.int_h = 0.0

    @classmethod
    def from_parameters(cls, values: dict[str, float]) -> "LqrLaw":
        """The law from the values of `parameter_fields()`."""
        gains = {gain_name(c, s): values[gain_name(c, s)] for c in COMMANDS for s in ERROR_STATES}
        return cls(gains, values["Phi_trim"], values["delta_e_trim"], values["theta_trim"])

    def commands(self, V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot) -> tuple[float, float]:
        """The commands (Phi, delta_e) for the measurement and reference at one sample."""
        ratio = max(-1.0, min(1.0, h_ref_dot / V_ref)) if V_ref > 0 else 0.0
        gamma_ref = math.asin(ratio)
        e = (V - V_ref, h - h_ref, gamma - gamma_ref, theta - self.theta_trim - gamma_ref, Q,
             self.int_V, self.int_h)
        k_phi, k_de = self._k
        phi = self.Phi_trim - sum(k * x for k, x in zip(k_phi, e))
        de = self.delta_e_trim - sum(k * x for k, x in zip(k_de, e))
        return phi, de

    def step(self, dt: float, V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot) -> tuple[float, float]:
        """Commands for the sample at the start of a frame of length dt, then advance the integrators."""
        u = self.commands(V, h, gamma, theta, Q, V_ref, h_ref, h_ref_dot)
        self.int_V += (V - V_ref) * dt
        self.int_h += (h - h_ref) * dt
        return u

    def state(self) -> list[float]:
        return [self.int_V, self.int_h]

    def set_state(self, state: list[float]) -> None:
        self.int_V, self.int_h = float(state[0]), float(state[1])
