"""The single-weight critic of the SACD laws, per error channel.

J^ = A^ phi(K e) with the optimal correction u* = -1/(2 r) dJ^/de and the
weight law A^' = -alpha sigma (sigma A^ + q e^2 + r u*^2), sigma = (dphi/de) u*
(eqs. 27-31 and 71-75).

- `tanh` (the paper): phi = tanh(K e), dphi/de = K (1 - tanh^2(K e)) is even in e,
  so u* has the same sign whatever the sign of e, and A^(0) = 0 never moves.
- `tanh2` (the improved variant): phi = tanh^2(K e), dphi/de = 2 K tanh(K e)
  (1 - tanh^2(K e)) is odd, so u* opposes the error when A^ > 0.
"""

from __future__ import annotations

import math
from math import tanh

BASES = ("tanh", "tanh2")


def gradient(basis: str, K: float, e: float) -> float:
    """dphi/de of the critic basis at error e."""
    t = math.tanh(K * e)
    if basis == "tanh":
        return K - K * t * t
    return 2.0 * K * t * (1.0 - t * t)


def correction(basis: str, K: float, r: float, A: float, e: float) -> tuple[float, float]:
    """(u*, dphi/de): the optimal part of the command and the basis gradient it came from."""
    t = tanh(K * e)  # gradient(), inline: this runs four times per frame
    lam = K - K * t * t if basis == "tanh" else 2.0 * K * t * (1.0 - t * t)
    return -0.5 / r * lam * A, lam


def weight_rates(alpha: float, q, r, A, e, u, lam) -> list[float]:
    """A^' for channels i sharing one Hamiltonian: -alpha sigma_i (sigma.A + e'q e + u'r u), diagonal q, r.

    The three sums run left to right in plain additions (not sum(), which Python 3.12 compensates)."""
    sigma = []
    sa = qe = ru = 0.0
    for li, ui, ai, qi, ei, ri in zip(lam, u, A, q, e, r):
        si = li * ui
        sigma.append(si)
        sa += si * ai
        qe += qi * ei * ei
        ru += ri * ui * ui
    bracket = sa + qe + ru
    return [-alpha * si * bracket for si in sigma]


def weight_rate(alpha: float, q: float, r: float, A: float, e: float, u: float, lam: float) -> float:
    """A^' of a channel with its own Hamiltonian (the velocity critic): weight_rates for one channel."""
    sigma = lam * u
    return -alpha * sigma * (sigma * A + q * e * e + r * u * u)
