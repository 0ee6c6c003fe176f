"""What the API's calls return: a Simulation (one run), a Gate (verdicts and JUnit text), a ContractCheck."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import Error

# The metrics a Simulation's repr shows: each tracked signal's error (names from the system's tracking).
KEY_METRICS = re.compile(r"^rms_|_err_(min|max)$")


@dataclass
class Simulation:
    """One run: its recorded signals, their units, its metrics (as metrics.json holds them), how it ended.

    result: a NumPy structured array, 'time' first and one field per recorded 'fmu.variable', as FMPy's
    simulate_fmu returns (pandas.DataFrame(sim.result) and fmpy.util.write_csv take it as it is)."""

    result: np.ndarray
    metrics: dict
    status: str  # ok | discard | error | interrupted | terminated | crashed | timeout | out of memory
    reason: str
    units: dict[str, str] = field(default_factory=dict)  # 'time' and every recorded name -> its unit ('' none)
    files: list[Path] = field(default_factory=list)  # [] unless out_dir was given
    step_times: np.ndarray | None = None  # with step_times=True: every step's call durations in µs per FMU

    def __getitem__(self, name: str) -> np.ndarray:
        return self.result[name]

    @property
    def names(self) -> list[str]:
        """The recorded fields: 'time' and every 'fmu.variable'."""
        return list(self.result.dtype.names)

    @property
    def time(self) -> np.ndarray:
        return self.result["time"]

    @property
    def step_timing(self) -> dict:
        """Each FMU's call-time statistics (metrics.json's step_timing), also for a run that died."""
        return self.metrics.get("step_timing", {})

    def flat_metrics(self) -> dict:
        """Every scalar of the metrics under a dotted name ('V_err_max', 'step_timing.plant.p99_us', ...):
        one row of a table, as pandas.DataFrame([sim.flat_metrics()]) makes it."""
        return flatten(self.metrics)

    def metrics_frame(self):
        """The metrics as a one-row pandas.DataFrame (needs pandas)."""
        try:
            import pandas as pd  # optional: only this method needs it
        except ImportError:
            raise Error("metrics_frame needs pandas (pip install pandas); flat_metrics() is the same as a dict") \
                from None
        return pd.DataFrame([self.flat_metrics()])

    def __repr__(self) -> str:
        m = self.metrics
        key = ", ".join(f"{k}={v:.4g}" for k, v in m.items() if KEY_METRICS.search(k) and isinstance(v, (int, float)))
        end = self.result["time"][-1] if len(self.result) else None
        span = f"t = {self.result['time'][0]:g}..{end:g} s" if end is not None else "nothing recorded"
        return (f"<Simulation {m.get('scenario', '?')} with {m.get('controller', '?')}: {self.status}, "
                f"{len(self.result)} rows x {len(self.names) - 1} signals, {span}" + (f"; {key}" if key else "")
                + ">")


def flatten(values: dict, prefix: str = "") -> dict:
    """Nested dicts as one dict of dotted names ('a.b.c'); the scalars (numbers, strings, None) are kept, lists
    are left out."""
    out: dict = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        elif isinstance(value, (int, float, str, bool)) or value is None:
            out[name] = value
    return out


@dataclass
class Verdict:
    """One of a gate's checks: a bound on an error, on a step time or a margin."""

    name: str
    passed: bool
    message: str
    kind: str = "failure"  # failure | error | skipped: how the JUnit file reports a check that did not pass


@dataclass
class Gate:
    """A gate's outcome: passed only if every check did; the JUnit XML as CI reads it; the run's metrics."""

    passed: bool
    verdicts: list[Verdict]
    junit: str
    simulation: Simulation

    def __bool__(self) -> bool:
        return self.passed

    def __repr__(self) -> str:
        failed = [v.name for v in self.verdicts if not v.passed]
        return (f"<Gate {'passed' if self.passed else 'FAILED'}: {len(self.verdicts)} checks"
                + (f", failed: {', '.join(failed)}" if failed else "") + ">")


@dataclass
class ContractCheck:
    """check_controller's answer: whether the FMU obeys the contract, every violation, and the smoke run's note."""

    obeys: bool
    violations: list[str]
    note: str = ""

    def __bool__(self) -> bool:
        return self.obeys
