"""Where the master's recorded rows go while a run is under way: sinks fed in blocks.

The master records each row into a small block buffer and hands full blocks (and,
about once a second, partial ones) to its sinks, so memory stays bounded whatever
the run length:
- `SeriesKeeper` keeps the series in memory for figures and callers, thinned by
  halving once it holds `cap` rows (every row still reaches the other sinks);
- other sinks: `cosim.reporting.results.CsvStream` (result.csv as the run goes)
  and `cosim.reporting.metrics.MetricsStream`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

BLOCK_ROWS = 512  # rows the master buffers before it hands them on
FLUSH_SECONDS = 1.0  # at most this long between two hand-overs of a partial block


class Sink(Protocol):
    def begin(self, names: list[str]) -> None: ...

    def write(self, times: np.ndarray, values: np.ndarray) -> None: ...


class SeriesKeeper:
    """The recorded series in memory; beyond `cap` rows, every other row is dropped (the stride doubles)."""

    def __init__(self, cap: int | None = None):
        self.cap = cap
        self.stride = 1
        self.seen = 0  # rows offered
        self._n = 0
        self._t = np.zeros(0)
        self._v = np.zeros((0, 0))
        self._last: tuple[float, np.ndarray] | None = None

    def begin(self, names: list[str]) -> None:
        size = min(self.cap or 4096, 4096)
        self._t, self._v = np.zeros(size), np.zeros((size, len(names)))
        self._n, self.seen, self.stride, self._last = 0, 0, 1, None

    def write(self, times: np.ndarray, values: np.ndarray) -> None:
        if len(times) == 0:
            return
        index = np.arange(self.seen, self.seen + len(times))
        self.seen += len(times)
        self._last = (float(times[-1]), values[-1].copy())
        keep = index % self.stride == 0
        while self.cap is not None and self._n + np.count_nonzero(keep) > self.cap:
            # Full: keep every other row of what is kept, and every other row from now on.
            half = (self._n + 1) // 2
            self._t[:half], self._v[:half] = self._t[:self._n:2], self._v[:self._n:2]
            self._n = half
            self.stride *= 2
            keep = index % self.stride == 0
        t, v = times[keep], values[keep]
        if self._n + len(t) > len(self._t):
            size = max(self._n + len(t), 2 * len(self._t))
            size = size if self.cap is None else min(size, self.cap)
            self._t = np.resize(self._t, size)
            self._v = np.resize(self._v, (size, self._v.shape[1]))
        self._t[self._n:self._n + len(t)] = t
        self._v[self._n:self._n + len(t)] = v
        self._n += len(t)

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) kept, always ending with the last row recorded."""
        t, v = self._t[:self._n].copy(), self._v[:self._n].copy()
        if self._last is not None and (self._n == 0 or t[-1] != self._last[0]):
            t = np.append(t, self._last[0])
            v = np.vstack([v, self._last[1]])
        return t, v
