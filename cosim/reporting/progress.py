"""A one-line progress bar on a terminal (nothing when the output is not a terminal)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """Call with (done, total); redraws at most ten times a second."""

    def __init__(self, label: str, stream=None, width: int = 30):
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.label, self.width = label, width
        self.t0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, done: float, total: float, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and done < total:
            return
        self._last = now
        frac = min(1.0, max(0.0, done / total)) if total else 1.0
        bar = "#" * int(frac * self.width)
        elapsed = now - self.t0
        eta = elapsed * (1 - frac) / frac if frac > 0 else 0.0
        self.stream.write(f"\r{self.label} [{bar:<{self.width}}] {100 * frac:5.1f}%  "
                          f"{elapsed:5.1f} s elapsed, {eta:5.1f} s left {note} ")
        self.stream.flush()

    def say(self, line: str) -> None:
        """Print one line of its own (a stall report) under the bar, which the next update redraws."""
        if self.enabled:
            self.stream.write("\r\033[K")
        self.stream.write(f"hfv-cosim: {self.label}: {line}\n")
        self.stream.flush()
        self._last = 0.0

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
