"""The Python API, for notebooks and scripts: `simulate`, `compare` and `margins`, as the command line has them.

Each checks its arguments as the command line checks its options and raises `InputError` (a ConfigError,
a ValueError) with the same one-line messages, naming the argument where the command line names the
option; nothing runs before they pass. A run whose FMUs fail or die is no exception: its status says so,
as the command line's exit code 1 does. The recorded signals come back as a NumPy structured array with
a 'time' field and one field per recorded variable ('plant.V', ...), FMPy's convention.

    import cosim
    sim = cosim.simulate(scenario="nominal", controller="sacd", stop_time=20)
    sim.status, sim.metrics["V_err_max"], sim["plant.V"]
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import catalog
from .config.scenario import load_scenario
from .engine.master import SCHEMES, ConfigError, RunResult
from .engine.pacing import MAX_FACTOR as REALTIME_MAX
from .engine.supervisor import DEFAULT_MAX_MEMORY_MB, MIN_MEMORY_MB, Limits
from .jobs import compare as compare_job
from .jobs import margins as margins_job
from .jobs.run import run_scenario
from .reporting.results import read_csv_blocks

__all__ = ["InputError", "Simulation", "simulate", "compare", "margins"]


class InputError(ConfigError):
    """An argument or an input file that cannot be used: the message names which, in one line."""


@dataclass
class Simulation:
    """One run: its recorded signals, its metrics (as metrics.json holds them), how it ended, its files."""

    result: np.ndarray  # structured: 'time' and every recorded 'fmu.variable'
    metrics: dict
    status: str  # ok | discard | error | interrupted | crashed | timeout | out of memory
    reason: str
    files: list[Path] = field(default_factory=list)  # [] unless out_dir was given

    def __getitem__(self, name: str) -> np.ndarray:
        return self.result[name]

    @property
    def names(self) -> list[str]:
        return list(self.result.dtype.names)


def _positive(name: str, value, integer: bool = False, low: float = 0.0, strict: bool = True):
    if value is None:
        return None
    kind_ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not kind_ok:
        raise InputError(f"{name}: {value!r} is not {'a whole number' if integer else 'a number'}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{name}: {value} is not a finite number")
    if value < low or (strict and value == low):
        raise InputError(f"{name}: must be {'>' if strict else '>='} {low:g}, got {value!r}")
    return value


def _run_options(timeout, max_memory_mb, scheme, **positive) -> None:
    """The checks every job's options share: the limits, the scheme, and positive numbers by name."""
    for name, value in dict(positive, timeout=timeout).items():
        _positive(name, value)
    _positive("max_memory_mb", max_memory_mb, low=MIN_MEMORY_MB, strict=False)
    if scheme is not None and scheme not in SCHEMES:
        raise InputError(f"scheme: must be {' or '.join(SCHEMES)}, got {scheme!r}")


def _overrides(parameters: dict | None) -> dict[str, dict]:
    """{'fmu.variable': value} (or already {fmu: {variable: value}}) as {fmu: {variable: value}}."""
    out: dict[str, dict] = {}
    for key, value in (parameters or {}).items():
        if isinstance(value, dict):
            out.setdefault(key, {}).update(value)
            continue
        fmu, dot, var = str(key).partition(".")
        if not (dot and fmu and var):
            raise InputError(f"parameters: expected 'FMU.VARIABLE', got {key!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise InputError(f"parameters {key}: {value} is not finite")
        out.setdefault(fmu, {})[var] = value
    return out


def _structured(names: list[str], times: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = np.empty(len(times), dtype=[("time", "f8"), *((n, "f8") for n in names)])
    out["time"] = times
    for i, n in enumerate(names):
        out[n] = values[:, i]
    return out


def _recorded(csv: Path, result: RunResult) -> np.ndarray:
    """Every recorded row, read back from result.csv (the run's series in memory may be thinned)."""
    if not csv.exists():
        return _structured(result.names, result.time, result.values)
    blocks = list(read_csv_blocks(csv))
    if not blocks:
        return _structured(result.names, np.zeros(0), np.zeros((0, len(result.names))))
    names = blocks[0][0]
    return _structured(names, np.concatenate([b[1] for b in blocks]), np.vstack([b[2] for b in blocks]))


def simulate(scenario: str = "nominal", controller: str | None = None, stop_time: float | None = None,
             step: float | None = None, scheme: str | None = None, parameters: dict | None = None,
             plant: str | None = None, record_every: int | None = None, out_dir: Path | str | None = None,
             figures: bool = False, timeout: float | None = None, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
             build_dir: Path | str | None = None, realtime: float | None = None) -> Simulation:
    """Run a scenario as `hfv-cosim run` does (the FMUs in a supervised child process) and return what it
    recorded. parameters: {'controller.kh1': 35, ...}, as `--set`; out_dir: keep result.csv, metrics.json
    (and, with figures=True, the figures) there; without it the files go to a temporary folder. The FMUs
    are built on first use into build_dir ($HFV_COSIM_BUILD_DIR, else ./build/fmus). realtime: pace the run
    to the wall clock, this many wall seconds per simulated second, as `--realtime` (the metrics then hold
    `realtime`); every run's metrics hold each FMU's `step_timing`."""
    _run_options(timeout, max_memory_mb, scheme, stop_time=stop_time, step=step)
    _positive("record_every", record_every, integer=True, low=1, strict=False)
    _positive("realtime", realtime)
    if realtime is not None and realtime > REALTIME_MAX:
        raise InputError(f"realtime: must be <= {REALTIME_MAX:g}, got {realtime!r}")
    if out_dir is not None and not str(out_dir).strip():
        raise InputError("out_dir is empty: give the folder to write to, or None")
    if figures and out_dir is None:
        raise InputError("figures: they are files: give out_dir too")
    overrides = _overrides(parameters)
    limits = Limits(timeout, max_memory_mb)
    build_dir = build_dir or catalog.default_build_dir()
    with tempfile.TemporaryDirectory(prefix="hfv-cosim-api-") as tmp:
        folder = Path(out_dir) if out_dir is not None else Path(tmp)
        if threading.active_count() > 1:
            # A process with threads (a Jupyter kernel, a GUI) is not forked: a lock another thread holds would
            # stay held in the child, and a kernel's output streams need their threads. The run is then
            # `hfv-cosim run` in a fresh interpreter, its files read back.
            return _simulate_in_a_new_interpreter(scenario, controller, stop_time, step, scheme, overrides, plant,
                                                  record_every, folder, figures, timeout, max_memory_mb, build_dir,
                                                  keep=out_dir is not None, realtime=realtime)
        out = run_scenario(scenario, folder, controller=controller, step=step, scheme=scheme, stop_time=stop_time,
                           build_dir=build_dir, figures=figures, record_every=record_every, overrides=overrides,
                           overrides_source="parameters", plant=plant, limits=limits, realtime=realtime)
        result = _recorded(folder / "result.csv", out.result)
    return Simulation(result, out.metrics, out.result.status, out.result.reason,
                      list(out.files) if out_dir is not None else [])


def _set_option(fmu: str, var: str, value) -> str:
    """A --set option that the command line reads back as this value."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (int, float)):
        text = repr(value)
    else:
        text = str(value)
        for kind in (int, float):
            try:
                kind(text)
            except ValueError:
                continue
            raise InputError(f"parameters {fmu}.{var}: the string {text!r} reads as a number on the command line")
        if text.lower() in ("true", "false"):
            raise InputError(f"parameters {fmu}.{var}: the string {text!r} reads as a Boolean on the command line")
    return f"{fmu}.{var}={text}"


def _simulate_in_a_new_interpreter(scenario, controller, stop_time, step, scheme, overrides, plant, record_every,
                                   folder: Path, figures, timeout, max_memory_mb, build_dir, keep: bool,
                                   realtime: float | None = None) -> Simulation:
    argv = [sys.executable, "-m", "cosim.cli", "run", "--scenario", str(scenario), "--out", str(folder),
            "--build-dir", str(build_dir), "--max-memory", repr(float(max_memory_mb))]
    for flag, value in (("--controller", controller), ("--stop-time", stop_time), ("--step", step),
                        ("--scheme", scheme), ("--record-every", record_every), ("--plant", plant),
                        ("--timeout", timeout), ("--realtime", realtime)):
        if value is not None:
            argv += [flag, str(value)]
    for fmu, values in overrides.items():
        for var, value in values.items():
            argv += ["--set", _set_option(fmu, var, value)]
    if not figures:
        argv.append("--no-figures")
    proc = subprocess.run(argv, capture_output=True, text=True, env=dict(os.environ, HFV_COSIM_BUILD_DIR=str(build_dir)))
    lines = [line for line in proc.stderr.splitlines() if line.startswith("hfv-cosim: ")]
    if proc.returncode == 2:
        message = lines[-1].removeprefix("hfv-cosim: error: ") if lines else proc.stderr.strip()
        raise ConfigError(message.replace("--set", "parameters"))
    metrics_file = folder / "metrics.json"
    if proc.returncode not in (0, 1) or not metrics_file.exists():
        raise RuntimeError(lines[-1] if lines else f"hfv-cosim run ended with exit code {proc.returncode}")
    metrics = json.loads(metrics_file.read_text())
    csv = folder / "result.csv"
    blocks = list(read_csv_blocks(csv)) if csv.exists() else []
    if blocks:
        result = _structured(blocks[0][0], np.concatenate([b[1] for b in blocks]), np.vstack([b[2] for b in blocks]))
    else:
        result = _structured([], np.zeros(0), np.zeros((0, 0)))
    files = sorted(p for p in folder.iterdir() if p.is_file()) if keep else []
    return Simulation(result, metrics, metrics.get("status", "error"), metrics.get("reason", ""), files)


def compare(scenario: str = "nominal", controllers: list[str] = ("sacd", "nbc", "lqr"), out_dir: Path | str | None = None,
            stop_time: float | None = None, step: float | None = None, scheme: str | None = None, jobs: int = 1,
            timeout: float | None = None, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
            build_dir: Path | str | None = None) -> list[dict]:
    """Run every controller on the scenario, each in its own process, as `hfv-cosim compare` does; the rows of
    comparison.csv as dicts (each with 'status' and 'reason'). out_dir: keep the comparison there."""
    _run_options(timeout, max_memory_mb, scheme, stop_time=stop_time, step=step)
    _positive("jobs", jobs, integer=True, low=1, strict=False)
    if isinstance(controllers, str):
        controllers = [c.strip() for c in controllers.split(",") if c.strip()]
    build_dir = build_dir or catalog.default_build_dir()
    with tempfile.TemporaryDirectory(prefix="hfv-cosim-api-") as tmp:
        folder = Path(out_dir) if out_dir is not None else Path(tmp)
        entries = compare_job.compare(scenario, list(controllers), folder, step=step, scheme=scheme,
                                      stop_time=stop_time, jobs=jobs, timeout=timeout, build_dir=build_dir,
                                      max_memory_mb=max_memory_mb)
        sc = load_scenario(scenario)
        return [compare_job.comparison_row(e, sc.system.tracking, sc.system.commands) for e in entries]


def margins(controller: str = "lqr", scenario: str = "small-step", channels: tuple[str, ...] = margins_job.CHANNELS,
            out_dir: Path | str | None = None, stop_time: float | None = None, workers: int = 2,
            timeout: float = 600.0, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
            build_dir: Path | str | None = None, **search) -> dict:
    """Gain and delay margins, loop by loop, as `hfv-cosim margins` finds them: margins.json's content.
    search: tol_db, tol_ms, max_gain_db, max_delay_ms, step, scheme, linear, overrides (as find_margins)."""
    _positive("workers", workers, integer=True, low=1, strict=False)
    known = {"tol_db", "tol_ms", "max_gain_db", "max_delay_ms", "step", "scheme", "linear", "overrides", "criterion"}
    unknown = sorted(set(search) - known)
    if unknown:
        raise InputError(f"margins: no argument {unknown[0]!r} (the search takes {', '.join(sorted(known))})")
    _run_options(timeout, max_memory_mb, search.get("scheme"), stop_time=stop_time,
                 **{name: search.get(name) for name in ("tol_db", "tol_ms", "max_gain_db", "max_delay_ms", "step")})
    build_dir = build_dir or catalog.default_build_dir()
    with tempfile.TemporaryDirectory(prefix="hfv-cosim-api-") as tmp:
        folder = Path(out_dir) if out_dir is not None else Path(tmp)
        return margins_job.find_margins(scenario, controller, tuple(channels), folder, workers=workers,
                                        stop_time=stop_time, timeout=timeout, build_dir=build_dir,
                                        figures=out_dir is not None, max_memory_mb=max_memory_mb, **search)
