"""Run metrics from the recorded series: tracking errors, command use, timing."""

from __future__ import annotations

import math

import numpy as np

from .master import RunResult


def _integral(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.trapezoid(y, t)) if len(t) > 1 else 0.0


def tracking(result: RunResult, name: str, signal: str, reference: str) -> dict[str, float]:
    """min, max, integral of |error| and RMS of error = signal - reference over the recorded run."""
    e = result.series(signal) - result.series(reference)
    t = result.time
    span = t[-1] - t[0] if len(t) > 1 else 0.0
    if len(e) == 0:
        return {f"{name}_err_min": math.nan, f"{name}_err_max": math.nan, f"iae_{name}": math.nan,
                f"rms_{name}": math.nan, f"{name}_err_final": math.nan}
    return {
        f"{name}_err_min": float(np.min(e)),
        f"{name}_err_max": float(np.max(e)),
        f"iae_{name}": _integral(np.abs(e), t),
        f"rms_{name}": math.sqrt(_integral(e * e, t) / span) if span > 0 else float(abs(e[0])),
        f"{name}_err_final": float(e[-1]),
    }


def command_use(result: RunResult, name: str, command: str, applied: str) -> dict[str, float]:
    """Range of a command, its effort and the time the plant's limits cut it (applied != commanded).

    Effort: RMS deviation from the first command (trim) and total variation (sum of |change|
    between records, which shows chatter).
    """
    u, ua, t = result.series(command), result.series(applied), result.time
    if len(u) == 0:
        return {f"{name}_{k}": math.nan for k in ("min", "max", "rms_dev", "variation", "saturated_time")}
    cut = (np.abs(u - ua) > 1e-9 * (1.0 + np.abs(u))).astype(float)
    span = t[-1] - t[0] if len(t) > 1 else 0.0
    dev = u - u[0]
    return {f"{name}_min": float(np.min(u)), f"{name}_max": float(np.max(u)),
            f"{name}_rms_dev": math.sqrt(_integral(dev * dev, t) / span) if span > 0 else 0.0,
            f"{name}_variation": float(np.sum(np.abs(np.diff(u)))),
            f"{name}_saturated_time": _integral(cut, t)}


def run_metrics(result: RunResult, trackings, commands) -> dict:
    """Everything metrics.json holds about one run."""
    sim_time = result.end_time - result.start_time
    m = {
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
        "recorded_points": len(result.time),
    }
    for tr in trackings:
        m.update(tracking(result, tr.name, tr.signal, tr.reference))
    for c in commands:
        m.update(command_use(result, c.name, c.command, c.applied))
    return m
