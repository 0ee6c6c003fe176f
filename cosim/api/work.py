"""The API calls' work, as it runs in the call's own process (cosim/api/child.py): each function takes a
Reporter and the checked arguments, runs the same job as the command line, and returns plain values."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.lib.recfunctions import repack_fields

from ..config.scenario import load_scenario
from ..engine.interrupt import Interrupted
from ..engine.supervisor import Limits
from ..jobs import compare as compare_job
from ..jobs import run_size
from ..jobs.campaign import run_campaign, tls_security
from ..jobs.contract_check import check_controller as check
from ..jobs.gate_run import run_gate
from ..jobs.margins import find_margins
from ..jobs.run import STEP_TIMES, prepare, run_scenario
from ..jobs.ssp import export_ssp as write_ssp
from ..reporting.results import TIME_UNIT, probe_outputs, read_csv_blocks
from .child import Reporter
from .errors import InputError
from .results import ContractCheck, Gate, Simulation, Verdict, flatten


def _folder(out_dir: Path | None, reporter: Reporter) -> Path:
    """out_dir, or the call's scratch folder (the caller removes it, however this process ends)."""
    return Path(out_dir) if out_dir is not None else reporter.scratch


def structured(names: list[str], times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """FMPy's shape: a structured array with 'time' and one float field per name."""
    out = np.empty(len(times), dtype=[("time", "f8"), *((n, "f8") for n in names)])
    out["time"] = times
    for i, n in enumerate(names):
        out[n] = values[:, i]
    return out


def read_series(csv: Path, names: list[str]) -> np.ndarray:
    """Every row of a result.csv (or step_times.csv) as a structured array; `names` if it has none."""
    blocks = list(read_csv_blocks(csv)) if csv.exists() else []
    if not blocks:
        return structured(names, np.zeros(0), np.zeros((0, len(names))))
    return structured(blocks[0][0], np.concatenate([b[1] for b in blocks]), np.vstack([b[2] for b in blocks]))


def _outputs(master, output: list[str]) -> list[str]:
    """output's names not recorded already, each checked against the FMUs' variables (InputError names it)."""
    recorded = [f"{c}.{v}" for c, v in master.record]
    for name in output:
        fmu, _, var = name.partition(".")
        f = master.fmus.get(fmu)
        if f is None or var not in f.vars:
            known = f"FMU {fmu!r} has no variable {var!r}" if f is not None else \
                f"the system has no FMU {fmu!r} ({', '.join(master.fmus)})"
            raise InputError(f"output: {name!r} is not a variable of the system: {known} (FMU.VARIABLE, e.g. "
                             f"{recorded[0]})")
    return [n for n in output if n not in recorded]


def simulate(reporter: Reporter, scenario: str, controller: str | None, stop_time: float | None,
             start_time: float | None, step: float | None, scheme: str | None, parameters: dict, plant: str | None,
             output: list[str] | None, record_every: int | None, out_dir: Path | None, figures: bool,
             step_times: bool, timeout: float | None, max_memory_mb: float, build_dir: str,
             realtime: float | None, force: bool) -> Simulation:
    """One run, as `hfv-cosim run`: the Simulation of what it recorded."""
    sc = load_scenario(scenario)
    if start_time is not None:
        sc = replace(sc, start_time=start_time)
    options = (controller, step, scheme, stop_time, build_dir, record_every, parameters, "parameters")
    prepared = prepare(sc, *options, plant=plant)
    extra = _outputs(prepared[1], output or [])
    if extra:  # variables the system does not record: recorded too, for this run
        sc = replace(sc, system=replace(sc.system, record=[*sc.system.record, *extra]))
        prepared = prepare(sc, *options, plant=plant)
    sc, master = prepared
    if not sc.stop_time > sc.start_time:
        raise InputError(f"start_time: {sc.start_time:g} s is not before the stop time {sc.stop_time:g} s")
    run_size.check_scenario(sc, master, force, step=step, stop_time=stop_time, record_every=record_every,
                            start_time=start_time, source=str(sc.path), step_times=step_times, paced=bool(realtime))
    folder = _folder(out_dir, reporter)
    out = run_scenario(sc, folder, figures=figures, progress=reporter.progress, limits=Limits(timeout, max_memory_mb),
                       realtime=realtime, step_times=step_times, on_stall=reporter.say, prepared=prepared)
    sim = _simulation(out, folder, keep=out_dir is not None)
    if step_times:
        sim.step_times = read_series(folder / STEP_TIMES, [])
    if output:
        sim.result = repack_fields(sim.result[["time", *output]])
        sim.units = {k: v for k, v in sim.units.items() if k in ("time", *output)}
    return sim


def compare(reporter: Reporter, scenario: str, controllers: list[str], out_dir: Path | None, stop_time, step, scheme,
            jobs: int, timeout, max_memory_mb: float, build_dir: str, force: bool) -> list[dict]:
    """Controllers side by side, as `hfv-cosim compare`: comparison.csv's rows; figures only into out_dir."""
    entries = compare_job.compare(scenario, controllers, _folder(out_dir, reporter), step=step, scheme=scheme,
                                  stop_time=stop_time, jobs=jobs, timeout=timeout, build_dir=build_dir,
                                  max_memory_mb=max_memory_mb, progress=reporter.progress,
                                  figures=out_dir is not None, force=force)
    sc = load_scenario(scenario)
    return [compare_job.comparison_row(e, sc.system.tracking, sc.system.commands) for e in entries]


def _security(tls: tuple[str, str, str] | None):
    if tls is None:
        return None
    return tls_security(*tls)


def margins(reporter: Reporter, scenario: str, controller: str, channels: tuple[str, ...], out_dir: Path | None,
            tls: tuple[str, str, str] | None, **options) -> dict:
    """Gain and delay margins, as `hfv-cosim margins`: margins.json's content."""
    folder = _folder(out_dir, reporter)
    kept = folder / "margins.json"
    kept.unlink(missing_ok=True)  # an earlier call's must not pass for this one's partial result
    try:
        return find_margins(scenario, controller, channels, folder, progress=reporter.progress,
                            security=_security(tls), figures=out_dir is not None, **options)
    except Interrupted:  # Ctrl-C: the trials so far, as margins.json keeps them
        if not kept.exists():
            raise
        return json.loads(kept.read_text())


def campaign(reporter: Reporter, scenario: str, controller: str, samples: int, uncertainty: str,
             out_dir: Path | None, tls: tuple[str, str, str] | None, **options) -> dict:
    """A Monte Carlo campaign, as `hfv-cosim campaign`: summary.json's content and every run's row (runs.jsonl's,
    flat, with their types: numbers stay numbers)."""
    folder = _folder(out_dir, reporter)
    summary = run_campaign(scenario, controller, samples, uncertainty, folder, progress=reporter.progress,
                           security=_security(tls), **options)
    runs = folder / "runs.jsonl"
    if not options.get("dry_run") and runs.exists():
        rows = {}
        for line in runs.read_text().splitlines():  # a run done again after a resume: its last row
            if line.strip():
                row = json.loads(line)
                rows[row["index"]] = flatten(row)
        summary["rows"] = [rows[i] for i in sorted(rows)]
    return summary


def export_ssp(reporter: Reporter, out: str, scenario: str, controller: str | None, step: float | None,
               build_dir: str) -> Path:
    """The scenario's system as an SSP package, as `hfv-cosim export-ssp`."""
    probe_outputs([Path(out)])
    sc, master = prepare(scenario, controller=controller, step=step, build_dir=build_dir)
    return write_ssp(master, out, sc.name, sc.start_time, sc.stop_time, sc.step)


def _simulation(out, folder: Path, keep: bool) -> Simulation:
    """A run_scenario's output as a Simulation, its rows read back from result.csv."""
    result = read_series(folder / "result.csv", out.result.names)
    units = {"time": TIME_UNIT, **out.result.units}  # as units.json has them
    return Simulation(result, out.metrics, out.result.status, out.result.reason, units,
                      list(out.files) if keep else [])


def gate(reporter: Reporter, scenario: str, controller: str, out_dir: Path | None, tls, **options) -> Gate:
    """A gate, as `hfv-cosim gate`: its verdicts, the JUnit text and the run."""
    folder = _folder(out_dir, reporter)
    outcome = run_gate(scenario, controller, folder, security=_security(tls), progress=reporter.progress,
                       on_stall=reporter.say, **options)
    sim = _simulation(outcome.run, folder, out_dir is not None)
    verdicts = [Verdict(c.name, c.passed, c.message, "passed" if c.passed else c.kind) for c in outcome.cases]
    return Gate(outcome.passed, verdicts, outcome.junit, sim)


def check_controller(reporter: Reporter, fmu: str, system: str, role: str, static: bool, scenario: str,
                     timeout: float | None, max_memory_mb: float, build_dir: str) -> ContractCheck:
    """The contract check, as `hfv-cosim check-controller`."""
    checked = check(fmu, system, role, static, scenario, Limits(timeout, max_memory_mb), build_dir)
    return ContractCheck(not checked.violations and not checked.interrupted, checked.violations, checked.note)
