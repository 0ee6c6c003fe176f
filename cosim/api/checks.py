"""gate and check_controller: `hfv-cosim gate` and `hfv-cosim check-controller` as functions, for CI in Python."""

from __future__ import annotations

from pathlib import Path

from ..config.scenario import PROJECT_SCENARIOS
from ..engine.master import SCHEMES
from ..engine.supervisor import DEFAULT_MAX_MEMORY_MB
from ..jobs.contract_check import CHECK_TIMEOUT
from ..jobs.gate_run import GATE_TIMEOUT
from . import arguments as arg
from .child import call, shown_call
from .errors import InputError
from .results import ContractCheck, Gate
from .runs import build_folder, limits
from .studies import scheduler_address, tls_files

SYSTEM = PROJECT_SCENARIOS / "hfv-system.toml"  # the system whose contract check_controller applies by default


def _bounds(name: str, value, positive: bool) -> dict[str, float]:
    """{'V': 0.5, ...}: each bound a number (NumPy's too)."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InputError(f"{name}: expected a dict {{NAME: bound}}, got {type(value).__name__} {value!r}")
    return {arg.text(name, k, optional=False): arg.number(f"{name}[{k!r}]", v, strict=positive)
            for k, v in value.items()}


def gate(scenario: str | Path = "nominal", controller: str | Path = "sacd", *, max_err: dict | None = None,
         max_step_us: dict | None = None, max_step_includes_max: bool = False,
         min_gain_margin_db: float | None = None, min_delay_margin_ms: float | None = None,
         junit: str | Path | None = None, out_dir: str | Path | None = None, stop_time: float | None = None,
         step: float | None = None, scheme: str | None = None, workers: int = 2, scheduler: str | None = None,
         tls=None, timeout: float = GATE_TIMEOUT, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
         build_dir: str | Path | None = None, force: bool = False, progress: bool | None = None) -> Gate:
    """Run the scenario and judge it, as `hfv-cosim gate`: a Gate, true only if every check passed, with
    each verdict, the JUnit XML text (also written to `junit` if given) and the run's Simulation.

    max_err: {signal: bound} on max |error| of tracked signals ({'V': 0.5, 'h': 2}); max_step_us:
    {fmu: µs} on the p99 of its doStep (with max_step_includes_max, its max too); min_gain_margin_db,
    min_delay_margin_ms: the loops must stay stable there (trials on Dask, as margins).

    >>> result = cosim.gate("small-step", "lqr", max_err={"V": 1.0}, stop_time=1, progress=False)
    >>> bool(result), [v.name for v in result.verdicts]
    (True, ['run completes', 'max |V~| <= 1'])
    """
    if not (max_err or max_step_us) and min_gain_margin_db is None and min_delay_margin_ms is None:
        raise InputError("gate needs at least one bound: max_err={signal: bound}, max_step_us={fmu: µs}, "
                         "min_gain_margin_db or min_delay_margin_ms")
    if max_step_includes_max and not max_step_us:
        raise InputError("max_step_includes_max needs max_step_us={fmu: µs}")
    files = tls_files(tls)
    options = dict(scenario=arg.text("scenario", scenario, optional=False),
                   controller=arg.text("controller", controller, optional=False),
                   bounds=_bounds("max_err", max_err, positive=False),
                   step_bounds=_bounds("max_step_us", max_step_us, positive=True),
                   with_max=bool(max_step_includes_max),
                   min_gain_db=arg.number("min_gain_margin_db", min_gain_margin_db),
                   min_delay_ms=arg.number("min_delay_margin_ms", min_delay_margin_ms),
                   junit=arg.text("junit", junit), out_dir=arg.folder("out_dir", out_dir), tls=files,
                   stop_time=arg.number("stop_time", stop_time), step=arg.number("step", step),
                   scheme=arg.choice("scheme", scheme, SCHEMES),
                   workers=arg.number("workers", workers, integer=True, low=1, strict=False),
                   scheduler=scheduler_address(scheduler, files), build_dir=build_folder(build_dir),
                   force=bool(force))
    options["timeout"], options["max_memory_mb"] = limits(timeout, max_memory_mb)
    return shown_call("cosim.api.work:gate", options, progress, "gate", "s")


def check_controller(fmu: str | Path, system: str | Path | None = None, role: str = "controller", *,
                     static: bool = False, scenario: str | Path = "nominal", timeout: float = CHECK_TIMEOUT,
                     max_memory_mb: float = DEFAULT_MAX_MEMORY_MB, build_dir: str | Path | None = None
                     ) -> ContractCheck:
    """Does the FMU obey the system's contract for `role`? As `hfv-cosim check-controller`: a ContractCheck,
    true if it does, with every violation (static checks, then a 2 s smoke run as the controller unless
    static=True) and the smoke run's note.

    >>> cosim.check_controller(build_dir / "LqrController.fmu").violations
    []
    """
    fmu_path = arg.text("fmu", fmu, optional=False)
    if not Path(fmu_path).is_file():
        raise InputError(f"fmu: {fmu_path}: no such file")
    options = dict(fmu=fmu_path, system=arg.text("system", system) or str(SYSTEM),
                   role=arg.text("role", role, optional=False), static=bool(static),
                   scenario=arg.text("scenario", scenario, optional=False), build_dir=build_folder(build_dir))
    options["timeout"], options["max_memory_mb"] = limits(timeout, max_memory_mb)
    return call("cosim.api.work:check_controller", options)
