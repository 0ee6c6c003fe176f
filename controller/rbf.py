"""Gaussian RBF networks W^T S(X) on a grid of centres, for the NBC baseline.

With diagonal widths on a grid, each node's activation is a product of one-dimensional
Gaussians, S = kron(s_1, ..., s_n), so the N = prod n_i activations cost sum n_i
exponentials and one Kronecker product. The weight vector is adapted in full.
"""

from __future__ import annotations

import numpy as np

from .fuzzy import Axis


class GridRbf:
    """Activations S(X) of the nodes of a grid over the axes."""

    def __init__(self, axes: list[Axis]):
        self.axes = list(axes)
        self._centres = [np.array(a.centres()) for a in self.axes]
        self._inv2s2 = [1.0 / (2.0 * a.sigma() ** 2) for a in self.axes]
        self.nodes = int(np.prod([a.n for a in self.axes]))

    def activations(self, values) -> np.ndarray:
        s = None
        for x, c, k in zip(values, self._centres, self._inv2s2):
            g = np.exp(-((x - c) ** 2) * k)
            s = g if s is None else np.multiply.outer(s, g).ravel()
        return s
