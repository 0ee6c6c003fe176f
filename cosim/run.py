"""One scenario run end to end: FMUs built, system checked, run, results, metrics and figures written."""

from __future__ import annotations

import hashlib
import platform
from dataclasses import dataclass, replace
from pathlib import Path

from . import catalog
from .figures import write_figures
from .master import SCHEMES, ConfigError, Master, RunResult
from .metrics import run_metrics
from .results import write_csv, write_json
from .scenario import Scenario, load_scenario, to_system


@dataclass
class RunOutput:
    result: RunResult
    metrics: dict
    files: list[Path]


def prepare(scenario: str | Scenario = "nominal", controller: str | None = None, step: float | None = None,
            scheme: str | None = None, stop_time: float | None = None,
            build_dir: Path | str = catalog.DEFAULT_BUILD_DIR,
            record_every: int | None = None, overrides: dict[str, dict] | None = None) -> tuple[Scenario, Master]:
    """The scenario with the overrides applied, and a Master checked against its FMUs."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    changes = {}
    if controller is not None:
        changes["controller"] = controller
    if step is not None:
        if not step > 0:
            raise ConfigError(f"--step must be positive, got {step}")
        changes["step"] = step
    if scheme is not None:
        if scheme not in SCHEMES:
            raise ConfigError(f"--scheme must be one of {', '.join(SCHEMES)}, got {scheme}")
        changes["scheme"] = scheme
    if stop_time is not None:
        changes["stop_time"] = stop_time
    if record_every is not None:
        if not (isinstance(record_every, int) and record_every >= 1):
            raise ConfigError(f"--record-every must be a positive integer, got {record_every}")
        changes["record_every"] = record_every
    if overrides:
        merged = {fmu: dict(values) for fmu, values in sc.parameters.items()}
        for fmu, values in overrides.items():
            if fmu not in sc.system.fmus:
                raise ConfigError(f"--set {fmu}.*: the system has no FMU '{fmu}' ({', '.join(sc.system.fmus)})")
            merged.setdefault(fmu, {}).update(values)
        changes["parameters"] = merged
    sc = replace(sc, **changes)
    system = to_system(sc, catalog.resolver(sc.controller, build_dir), catalog.implied_parameters(sc.controller))
    return sc, Master(system)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run_scenario(scenario: str | Scenario = "nominal", out_dir: Path | str = "results/nominal",
                 controller: str | None = None, step: float | None = None, scheme: str | None = None,
                 stop_time: float | None = None, build_dir: Path | str = catalog.DEFAULT_BUILD_DIR,
                 figures: bool = True, progress=None, record_every: int | None = None,
                 overrides: dict[str, dict] | None = None) -> RunOutput:
    """Run a scenario and write result.csv, metrics.json and the figures into out_dir."""
    sc, master = prepare(scenario, controller, step, scheme, stop_time, build_dir, record_every, overrides)
    result = master.run(sc.stop_time, sc.step, sc.scheme, sc.start_time, sc.record_every, progress)
    out_dir = Path(out_dir)
    metrics = run_metrics(result, sc.system.tracking, sc.system.commands)
    metrics.update(scenario=sc.name, scenario_file=str(sc.path), controller=sc.controller,
                   parameters={c.name: c.parameters for c in master.system.components},
                   record_every=sc.record_every,
                   fmus={c.name: {"file": str(c.fmu), "sha256": _sha256(c.fmu)} for c in master.system.components},
                   host=platform.node(), python=platform.python_version(), log=result.log[-50:])
    files = [write_csv(out_dir / "result.csv", result), write_json(out_dir / "metrics.json", metrics)]
    if figures:
        files += write_figures(result, sc.system.figures, out_dir,
                               title=f"{sc.name}, {sc.controller}, {sc.scheme}, step {sc.step:g} s")
    return RunOutput(result, metrics, files)
