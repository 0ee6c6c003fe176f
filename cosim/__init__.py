"""The co-simulation master, its command-line interface and the jobs it runs (docs/architecture.md).

The Python API (cosim/api/, docs/master.md): every command as a function.

    import cosim
    sim = cosim.simulate("nominal", "sacd", stop_time=20)   # a Simulation: sim["plant.V"], sim.units, ...
    rows = cosim.compare("nominal", ["sacd", "lqr"])          # comparison.csv's rows
"""

from plant_fmu import __version__  # one version for the package and every FMU it builds

API = ("simulate", "compare", "margins", "campaign", "gate", "check_controller", "export_ssp", "build",
       "scenarios", "controllers", "shutdown", "Simulation", "Gate", "Verdict", "ContractCheck",
       "Error", "ConfigError", "InputError", "BuildError", "RunInterrupted")
__all__ = ["__version__", *API]


def __getattr__(name: str):
    """The API's names, imported on first use: a process that only runs a campaign's run or the command line
    does not pay for importing every job."""
    if name in API:
        from . import api  # heavy: imported on use (every job and its imports)

        return getattr(api, name)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")


def __dir__() -> list[str]:
    """What tab completion offers: the API's names."""
    return sorted([*globals(), *API])
