"""What the tool has and makes: the scenario and controller lists, the native FMUs, SSP packages."""

from __future__ import annotations

from pathlib import Path

from plant_fmu.build import BuildError as PlantBuildError
from plant_fmu.build import build as build_native
from plant_fmu.build import describe_built

from ..config.catalog import CONTROLLERS
from ..config.scenario import listed_scenarios, load_scenario
from . import arguments as arg
from .child import call
from .errors import BuildError, InputError
from .runs import build_folder


def scenarios() -> list[dict]:
    """The scenarios a name finds (./scenarios first, then the bundled ones), as `hfv-cosim scenarios` lists
    them: each {'name', 'description', 'file', 'stop_time', 'step'}.

    >>> [s["name"] for s in cosim.scenarios()][:2]
    ['large-maneuver', 'nominal']
    """
    out = []
    for name, file in listed_scenarios():
        sc = load_scenario(str(file))
        out.append({"name": name, "description": sc.description, "file": file, "stop_time": sc.stop_time,
                    "step": sc.step})
    return out


def controllers() -> dict[str, str]:
    """The controller names `controller=` takes, each with what it is (any .fmu file is taken too).

    >>> sorted(cosim.controllers())
    ['lqr', 'nbc', 'sacd', 'sacd-improved']
    """
    return dict(CONTROLLERS)


def build(out_dir: str | Path | None = None, platforms: str | list[str] | None = None) -> list[dict]:
    """Build the native FMUs (plant and reference generator, each as FMI 2.0 and 3.0), as `hfv-cosim build`:
    each {'file', 'fmi_version', 'platforms', 'sha256'}. out_dir: default $HFV_COSIM_BUILD_DIR, else
    ./build/fmus; platforms: e.g. 'x86_64-linux,x86_64-windows' (default: every one with a compiler here).

    >>> [f["fmi_version"] for f in cosim.build(build_dir)]
    ['2.0', '3.0', '2.0', '3.0']
    """
    folder = build_folder(out_dir)
    chosen = arg.names("platforms", platforms) if platforms is not None else None
    try:
        build_native(folder, chosen)
    except PlantBuildError as exc:
        raise BuildError(str(exc)) from None
    return describe_built(folder)


def export_ssp(out: str | Path, scenario: str | Path = "nominal", controller: str | Path | None = None,
               step: float | None = None, build_dir: str | Path | None = None) -> Path:
    """Write the scenario's system as an SSP 1.0 package (the FMUs inside, parameter values bound into them),
    as `hfv-cosim export-ssp`: the .ssp file's path. Another master (libcosim, ecos, FMPy's simulate_ssp)
    runs it with the Jacobi scheme: compare with `simulate(..., scheme="jacobi")`.

    >>> cosim.export_ssp(tmp / "lqr.ssp", "nominal", "lqr").name
    'lqr.ssp'
    """
    target = Path(arg.text("out", out, optional=False))
    if target.is_dir():
        raise InputError(f"out: {target} is a folder: give the .ssp file to write")
    options = dict(out=str(target), scenario=arg.text("scenario", scenario, optional=False),
                   controller=arg.text("controller", controller), step=arg.number("step", step),
                   build_dir=build_folder(build_dir))
    return call("cosim.api.work:export_ssp", options)

