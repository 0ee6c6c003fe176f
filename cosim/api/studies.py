"""margins and campaign: the studies of many runs on Dask, `hfv-cosim margins` and `hfv-cosim campaign` as functions.

Dask runs in the call's own process (cosim/api/child.py), never in the caller's: a script needs no
`if __name__ == "__main__":` guard, and no Dask thread or process outlives the call.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..config.scenario import PROJECT_SCENARIOS
from ..engine.master import SCHEMES
from ..engine.supervisor import DEFAULT_MAX_MEMORY_MB
from ..jobs.margins import CHANNELS, Criterion
from . import arguments as arg
from .child import shown_call
from .errors import InputError
from .runs import build_folder, limits

DEFAULT_UNCERTAINTY = PROJECT_SCENARIOS / "uncertainty-default.toml"  # as the command line's
SEARCH = ("tol_db", "tol_ms", "max_gain_db", "max_delay_ms", "step")  # margins' positive numbers


def tls_files(tls) -> tuple[str, str, str] | None:
    """tls=(ca_file, cert_file, key_file): the Dask TLS files, each an existing file."""
    if tls is None:
        return None
    if isinstance(tls, (str, Path)) or len(tls) != 3:
        raise InputError("tls: expected (ca_file, cert_file, key_file)")
    files = tuple(arg.text(f"tls[{i}]", f, optional=False) for i, f in enumerate(tls))
    for i, f in enumerate(files):
        if not Path(f).is_file():
            raise InputError(f"tls[{i}]: {f}: no such file")
    return files


def scheduler_address(scheduler, tls) -> str | None:
    address = arg.text("scheduler", scheduler)
    if address is not None and address.startswith("tls://") and tls is None:
        raise InputError(f"scheduler {address}: a tls:// scheduler needs tls=(ca_file, cert_file, key_file)")
    return address


def margins(controller: str | Path = "lqr", scenario: str | Path = "small-step",
            channels: str | Sequence[str] = CHANNELS, out_dir: str | Path | None = None,
            stop_time: float | None = None, workers: int = 2, timeout: float = 600.0,
            max_memory_mb: float = DEFAULT_MAX_MEMORY_MB, build_dir: str | Path | None = None, *,
            scheduler: str | None = None, tls: Sequence[str | Path] | None = None, parameters: dict | None = None,
            linear: bool = False, scheme: str | None = None, criterion: Criterion | None = None,
            force: bool = False, progress: bool | None = None, **search) -> dict:
    """Gain and delay margins, loop by loop, as `hfv-cosim margins` finds them: margins.json's content.

    channels: 'Phi', 'delta_e', 'all' or a list; search: tol_db, tol_ms, max_gain_db, max_delay_ms, step;
    scheduler: a Dask scheduler's address (default: a local cluster of `workers`), tls=(ca, cert, key)
    for a tls:// one; parameters: {'fmu.var': value} for every trial; out_dir: keep margins.json, .md and
    the figures there; linear: also the linear prediction (LQR).

    >>> found = cosim.margins("lqr", channels="Phi", max_gain_db=6, tol_db=1, max_delay_ms=20, tol_ms=5,
    ...                       stop_time=20, progress=False)
    >>> sorted(found["margins"]["Phi"])
    ['delay', 'gain_down', 'gain_up']
    """
    unknown = sorted(set(search) - set(SEARCH))
    if unknown:
        raise InputError(f"margins: no argument {unknown[0]!r} (the search takes {', '.join(SEARCH)})")
    files = tls_files(tls)
    options = dict(scenario=arg.text("scenario", scenario, optional=False),
                   controller=arg.text("controller", controller, optional=False),
                   channels=tuple(arg.names("channels", channels, choices=CHANNELS, all_word="all")),
                   out_dir=arg.folder("out_dir", out_dir), tls=files,
                   stop_time=arg.number("stop_time", stop_time),
                   workers=arg.number("workers", workers, integer=True, low=1, strict=False),
                   scheduler=scheduler_address(scheduler, files), build_dir=build_folder(build_dir),
                   scheme=arg.choice("scheme", scheme, SCHEMES), linear=bool(linear),
                   overrides=arg.parameters(parameters) or None, force=bool(force),
                   **{name: arg.number(name, value) for name, value in search.items()})
    if criterion is not None:
        options["criterion"] = criterion
    options["timeout"], options["max_memory_mb"] = limits(timeout, max_memory_mb)
    return shown_call("cosim.api.work:margins", options, progress, "margins", "trials")


def campaign(scenario: str | Path = "nominal", controller: str | Path = "sacd", samples: int = 20,
             uncertainty: str | Path | None = None, out_dir: str | Path | None = None, *, seed: int = 0,
             workers: int = 2, scheduler: str | None = None, tls: Sequence[str | Path] | None = None,
             timeout: float = 600.0, stop_time: float | None = None, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
             build_dir: str | Path | None = None, dry_run: bool = False, force: bool = False,
             progress: bool | None = None) -> dict:
    """A Monte Carlo robustness campaign on Dask, as `hfv-cosim campaign`: summary.json's content, with every
    run's row under 'rows', flat and typed (`pandas.DataFrame(summary["rows"])`).

    uncertainty: an uncertainty-set file (default: the bundled one, `hfv-cosim init` copies it); out_dir:
    where runs.csv, the summary and the figures go; the same call with the same out_dir resumes an
    interrupted campaign (without it they go to a temporary folder); dry_run: check and draw, run nothing.

    >>> summary = cosim.campaign("nominal", "lqr", samples=2, stop_time=1, progress=False)
    >>> summary["runs"], len(summary["rows"])
    (2, 2)
    """
    files = tls_files(tls)
    options = dict(scenario=arg.text("scenario", scenario, optional=False),
                   controller=arg.text("controller", controller, optional=False),
                   samples=arg.number("samples", samples, integer=True, low=1, strict=False),
                   uncertainty=arg.text("uncertainty", uncertainty) or str(DEFAULT_UNCERTAINTY),
                   out_dir=arg.folder("out_dir", out_dir), tls=files,
                   seed=arg.number("seed", seed, integer=True, low=0, strict=False),
                   workers=arg.number("workers", workers, integer=True, low=1, strict=False),
                   scheduler=scheduler_address(scheduler, files), stop_time=arg.number("stop_time", stop_time),
                   build_dir=build_folder(build_dir), dry_run=bool(dry_run), force=bool(force))
    options["timeout"], options["max_memory_mb"] = limits(timeout, max_memory_mb)
    if options["timeout"] is None:
        raise InputError("timeout: a campaign's runs need one (seconds per run)")
    return shown_call("cosim.api.work:campaign", options, progress, "campaign", "runs")
