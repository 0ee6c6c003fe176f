"""Durations as a person reads them: in the unit that suits their size."""

from __future__ import annotations

import math


def duration(us: float) -> str:
    """A duration given in µs, in the unit that reads best: '812 ns', '17.8 µs', '3.25 ms', '1.2 s'."""
    if not math.isfinite(us):
        return "-"
    for scale, unit in ((1e6, "s"), (1e3, "ms"), (1.0, "µs"), (1e-3, "ns")):
        shown = float(f"{us / scale:.3g}")  # rounded first: 999.7 µs reads 1 ms, not 1e+03 µs
        if abs(shown) >= 1 or unit == "ns":
            return f"{shown:g} {unit}"
    raise AssertionError("unreachable: the last unit always returns")
