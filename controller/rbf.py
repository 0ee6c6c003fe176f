"""Gaussian RBF networks W^T S(X) on a grid of centres, for the NBC baseline.

With diagonal widths on a grid, each node's activation is a product of one-dimensional
Gaussians, S = kron(s_1, ..., s_n), so the N = prod n_i activations cost sum n_i
exponentials and one Kronecker product. The weight vector is adapted in full.
"""

from __future__ import annotations

import itertools

import numpy as np

from .fuzzy import Axis


class GridRbf:
    """Activations S(X) of the nodes of a grid over the axes."""

    def __init__(self, axes: list[Axis]):
        self.axes = list(axes)
        self._centres = [np.array(a.centres()) for a in self.axes]
        self._inv2s2 = [1.0 / (2.0 * a.sigma() ** 2) for a in self.axes]
        self.nodes = int(np.prod([a.n for a in self.axes]))
        # Every axis's Gaussians in one array and one exp; then each node's product gathered by index,
        # factors in axis order as in the Kronecker product (numpy's per-call cost, not the
        # arithmetic, is what the per-axis version pays: docs/controllers.md).
        sizes = [a.n for a in self.axes]
        self._which = np.repeat(np.arange(len(sizes)), sizes)  # the axis of each Gaussian
        self._all_centres = np.concatenate(self._centres)
        self._all_inv2s2 = np.repeat(self._inv2s2, sizes)
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._factor = (np.array(list(itertools.product(*(range(n) for n in sizes))), dtype=np.intp).T
                        + offsets[:, None]) if sizes else np.zeros((0, 1), dtype=np.intp)

    def activations(self, values) -> np.ndarray:
        x = np.array(values, dtype=float)[self._which]
        d = x - self._all_centres
        factors = np.exp(-(d * d) * self._all_inv2s2)[self._factor]  # (axes, nodes)
        s = factors[0]
        for row in factors[1:]:
            s = s * row
        return s

    def activations_reference(self, values) -> np.ndarray:
        """What `activations` computes, axis by axis (a test holds the two to the bit)."""
        s = None
        for x, c, k in zip(values, self._centres, self._inv2s2):
            g = np.exp(-((x - c) ** 2) * k)
            s = g if s is None else np.multiply.outer(s, g).ravel()
        return s
