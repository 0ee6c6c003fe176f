"""Run metrics from the recorded rows: tracking errors, command use, timing.

`MetricsStream` is a recording sink: it takes every recorded row as the run goes
(so the metrics cover every row even when the series kept in memory is thinned)
and keeps only running sums, added left to right, so that the numbers do not depend on how
the rows were cut into blocks. `run_metrics` gives the same numbers for a finished result's series.
"""

from __future__ import annotations

import math

import numpy as np

from ..engine.master import RunResult
from ..engine.timing import METHOD


def running_sum(total: float, terms: np.ndarray) -> float:
    """total + terms[0] + terms[1] + ..., strictly left to right.

    np.sum adds pairwise in blocks whose bounds depend on the length; the rows arrive in blocks
    cut by wall-clock time (a flush at least once a second), so that order would make the last
    bits of an integral depend on the machine's speed. A running sum does not."""
    if len(terms) == 0:
        return total
    return float(np.cumsum(np.concatenate([[total], terms]))[-1])


class _Trapezoid:
    """The trapezoid integral of y(t) over rows given in blocks; the same bits however they are cut."""

    def __init__(self) -> None:
        self.total = 0.0
        self._last: tuple[float, float] | None = None

    def add(self, t: np.ndarray, y: np.ndarray) -> None:
        if self._last is not None:
            t = np.concatenate([[self._last[0]], t])
            y = np.concatenate([[self._last[1]], y])
        if len(t) > 1:
            self.total = running_sum(self.total, np.diff(t) * (y[1:] + y[:-1]) / 2.0)
        self._last = (float(t[-1]), float(y[-1]))


class _Tracking:
    """min, max, integral of |e|, RMS and final value of e = signal - reference."""

    def __init__(self, name: str, i_signal: int, i_reference: int):
        self.name, self.i, self.j = name, i_signal, i_reference
        self.lo, self.hi, self.final = math.inf, -math.inf, math.nan
        self.iae, self.ise = _Trapezoid(), _Trapezoid()

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        e = v[:, self.i] - v[:, self.j]
        # np.minimum/np.maximum keep a NaN (a refused record): a gate on NaN fails, as it must.
        self.lo, self.hi = float(np.minimum(self.lo, np.min(e))), float(np.maximum(self.hi, np.max(e)))
        self.final = float(e[-1])
        self.iae.add(t, np.abs(e))
        self.ise.add(t, e * e)

    def result(self, span: float, n: int) -> dict[str, float]:
        name = self.name
        if n == 0:
            return {f"{name}_err_min": math.nan, f"{name}_err_max": math.nan, f"iae_{name}": math.nan,
                    f"rms_{name}": math.nan, f"{name}_err_final": math.nan}
        return {f"{name}_err_min": self.lo, f"{name}_err_max": self.hi, f"iae_{name}": self.iae.total,
                f"rms_{name}": math.sqrt(self.ise.total / span) if span > 0 else abs(self.final),
                f"{name}_err_final": self.final}


class _CommandUse:
    """Range of a command, its effort and the time the plant's limits cut it (applied != commanded).

    Effort: RMS deviation from the first command (trim) and total variation (sum of |change|
    between records, which shows chatter).
    """

    def __init__(self, name: str, i_command: int, i_applied: int):
        self.name, self.i, self.j = name, i_command, i_applied
        self.lo, self.hi, self.first, self.prev = math.inf, -math.inf, None, None
        self.variation = 0.0
        self.dev2, self.cut = _Trapezoid(), _Trapezoid()

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        u, ua = v[:, self.i], v[:, self.j]
        if self.first is None:
            self.first = float(u[0])
        self.lo, self.hi = float(np.minimum(self.lo, np.min(u))), float(np.maximum(self.hi, np.max(u)))
        seq = u if self.prev is None else np.concatenate([[self.prev], u])
        self.variation = running_sum(self.variation, np.abs(np.diff(seq)))
        self.prev = float(u[-1])
        self.dev2.add(t, (u - self.first) ** 2)
        self.cut.add(t, (np.abs(u - ua) > 1e-9 * (1.0 + np.abs(u))).astype(float))

    def result(self, span: float, n: int) -> dict[str, float]:
        name = self.name
        if n == 0:
            return {f"{name}_{k}": math.nan for k in ("min", "max", "rms_dev", "variation", "saturated_time")}
        return {f"{name}_min": self.lo, f"{name}_max": self.hi,
                f"{name}_rms_dev": math.sqrt(self.dev2.total / span) if span > 0 else 0.0,
                f"{name}_variation": self.variation, f"{name}_saturated_time": self.cut.total}


class _Indicator:
    """The time a 0/1 signal spends at 1 (above one half)."""

    def __init__(self, name: str, i: int):
        self.name, self.i = name, i
        self.time = _Trapezoid()

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        self.time.add(t, (v[:, self.i] > 0.5).astype(float))

    def result(self, span: float, n: int) -> dict[str, float]:
        return {f"{self.name}_time": self.time.total if n else math.nan}


class MetricsStream:
    """A recording sink that accumulates the tracking, command and indicator metrics of the system file."""

    def __init__(self, trackings, commands, indicators: dict[str, str] | None = None):
        self.trackings, self.commands = list(trackings), list(commands)
        self.indicators = dict(indicators or {})
        self._parts: list = []
        self.n = 0
        self.t_first = self.t_last = math.nan

    def begin(self, names: list[str]) -> None:
        col = {n: i for i, n in enumerate(names)}
        self._parts = [_Tracking(t.name, col[t.signal], col[t.reference]) for t in self.trackings]
        self._parts += [_CommandUse(c.name, col[c.command], col[c.applied]) for c in self.commands]
        self._parts += [_Indicator(name, col[ref]) for name, ref in self.indicators.items()]
        self.n, self.t_first, self.t_last = 0, math.nan, math.nan

    def write(self, times: np.ndarray, values: np.ndarray) -> None:
        if len(times) == 0:
            return
        if self.n == 0:
            self.t_first = float(times[0])
        self.n += len(times)
        self.t_last = float(times[-1])
        for part in self._parts:
            part.add(times, values)

    def metrics(self, result: RunResult) -> dict:
        """Everything metrics.json holds about one run."""
        span = self.t_last - self.t_first if self.n > 1 else 0.0
        m = timing(result)
        m["recorded_points"] = self.n
        for part in self._parts:
            m.update(part.result(span, self.n))
        return m


def timing(result: RunResult) -> dict:
    """How the run ended and what it cost: the whole loop, every FMU's calls, and a paced run's frames."""
    sim_time = result.end_time - result.start_time
    measured = {}
    if result.timing is not None:
        measured = {"step_timing": result.timing.summary(), "step_timing_method": METHOD}
        if result.timing.realtime is not None:
            measured["realtime"] = result.timing.realtime_summary(result.loop_time, sim_time, result.status == "ok")
    return {
        "status": result.status,
        "reason": result.reason,
        "steps": result.steps,
        "sim_time": sim_time,
        "end_time": result.end_time,
        "stop_time": result.stop_time,
        "step": result.step,
        "scheme": result.scheme,
        "wall_time": result.wall_time,
        "real_time_factor": sim_time / result.wall_time if result.wall_time > 0 else math.nan,
        "loop_time": result.loop_time,
        "us_per_step": 1e6 * result.loop_time / result.steps if result.steps else math.nan,
        **measured,
        **({"fault": result.fault} if result.fault else {}),
    }


def run_metrics(result: RunResult, trackings, commands, indicators: dict[str, str] | None = None) -> dict:
    """The metrics of a finished result, from its series (every row, unless the series was thinned)."""
    stream = MetricsStream(trackings, commands, indicators)
    stream.begin(result.names)
    stream.write(result.time, result.values)
    return stream.metrics(result)
