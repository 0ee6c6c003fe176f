"""simulate and compare: `hfv-cosim run` and `hfv-cosim compare` as functions."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..config import catalog
from ..engine.master import SCHEMES
from ..engine.pacing import MAX_FACTOR as REALTIME_MAX
from ..engine.supervisor import DEFAULT_MAX_MEMORY_MB, MIN_MEMORY_MB
from ..jobs.gate_run import GATE_TIMEOUT
from . import arguments as arg
from .child import shown_call
from .errors import InputError
from .results import Simulation


def limits(timeout, max_memory_mb) -> tuple[float | None, float]:
    """The supervised child's limits, checked."""
    return arg.number("timeout", timeout), arg.number("max_memory_mb", max_memory_mb, low=MIN_MEMORY_MB, strict=False)


def build_folder(build_dir) -> str:
    """Where the FMUs are built on first use: build_dir, else $HFV_COSIM_BUILD_DIR, else ./build/fmus."""
    return str(arg.folder("build_dir", build_dir) or catalog.default_build_dir())


def simulate(scenario: str | Path = "nominal", controller: str | Path | None = None, stop_time: float | None = None,
             step: float | None = None, scheme: str | None = None, parameters: dict | None = None,
             plant: str | Path | None = None, record_every: int | None = None, out_dir: str | Path | None = None,
             figures: bool = False, timeout: float | None = None, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
             build_dir: str | Path | None = None, realtime: float | None = None, *, start_time: float | None = None,
             output: Sequence[str] | None = None, step_times: bool = False, force: bool = False,
             progress: bool | None = None) -> Simulation:
    """Run a scenario as `hfv-cosim run` does and return what it recorded.

    The FMUs run in a supervised process of their own: a controller that crashes, hangs or eats memory
    ends the run with a status saying so (`sim.status`, `sim.reason`), never this process.

    scenario, controller: a name (`cosim.scenarios()`, `cosim.controllers()`) or a file (.toml, .fmu).
    parameters: {'controller.kh1': 35, ...} as `--set`; output: the 'fmu.variable' names to return
    (default: the system's recorded ones); start_time, stop_time, step in seconds; out_dir: keep
    result.csv, metrics.json, units.json (and with figures=True the figures) there; step_times: also
    return every step's call durations (`sim.step_times`, µs); realtime: wall seconds per simulated
    second; force: run even beyond 1e8 steps or 1 GB recorded; progress: a bar (None: on a terminal or
    in a notebook). Ctrl-C raises `cosim.RunInterrupted` (a KeyboardInterrupt) whose `partial` is the
    Simulation up to where it stopped.

    >>> sim = cosim.simulate("nominal", "lqr", stop_time=2, progress=False)
    >>> sim.status, sim.units["plant.V"], round(float(sim["plant.V"][-1]))
    ('ok', 'ft/s', 7700)
    """
    options = dict(
        scenario=arg.text("scenario", scenario, optional=False), controller=arg.text("controller", controller),
        stop_time=arg.number("stop_time", stop_time), start_time=arg.number("start_time", start_time, strict=False,
                                                                               low=-1e300),
        step=arg.number("step", step), scheme=arg.choice("scheme", scheme, SCHEMES),
        parameters=arg.parameters(parameters), plant=arg.text("plant", plant),
        output=list(dict.fromkeys(arg.names("output", output))) if output is not None else None,
        record_every=arg.number("record_every", record_every, integer=True, low=1, strict=False),
        out_dir=arg.folder("out_dir", out_dir), figures=bool(figures), step_times=bool(step_times),
        realtime=arg.number("realtime", realtime, high=REALTIME_MAX), build_dir=build_folder(build_dir),
        force=bool(force))
    options["timeout"], options["max_memory_mb"] = limits(timeout, max_memory_mb)
    if figures and out_dir is None:
        raise InputError("figures: they are files: give out_dir too")
    return shown_call("cosim.api.work:simulate", options, progress, f"simulate {Path(options['scenario']).stem}",
                      "s")


def compare(scenario: str | Path = "nominal", controllers: str | Sequence[str | Path] = ("sacd", "nbc", "lqr"),
            out_dir: str | Path | None = None, stop_time: float | None = None, step: float | None = None,
            scheme: str | None = None, jobs: int = 1, timeout: float | None = GATE_TIMEOUT,
            max_memory_mb: float = DEFAULT_MAX_MEMORY_MB, build_dir: str | Path | None = None, *,
            force: bool = False, progress: bool | None = None) -> list[dict]:
    """Run each controller on the scenario in its own process, as `hfv-cosim compare`; comparison.csv's rows
    as dicts (each with 'controller', 'status', 'reason' and the error metrics: `pandas.DataFrame(rows)`).

    controllers: 'sacd,lqr' or a list of names and .fmu files; out_dir: keep comparison.csv, .md and the
    overlay figures there (without it no figure is drawn); jobs: runs at once; timeout: seconds each run may
    take (the command line's default, a hung controller is stopped); force: run each even beyond
    1e8 steps or 1 GB recorded.

    >>> rows = cosim.compare("nominal", ["lqr", "nbc"], stop_time=1, progress=False)
    >>> [(r["controller"], r["status"]) for r in rows]
    [('lqr', 'ok'), ('nbc', 'ok')]
    """
    options = dict(scenario=arg.text("scenario", scenario, optional=False), controllers=arg.names("controllers",
                                                                                                  controllers),
                   out_dir=arg.folder("out_dir", out_dir), stop_time=arg.number("stop_time", stop_time),
                   step=arg.number("step", step), scheme=arg.choice("scheme", scheme, SCHEMES),
                   jobs=arg.number("jobs", jobs, integer=True, low=1, strict=False), build_dir=build_folder(build_dir),
                   force=bool(force))
    options["timeout"], options["max_memory_mb"] = limits(timeout, max_memory_mb)
    return shown_call("cosim.api.work:compare", options, progress, "compare", "runs")
