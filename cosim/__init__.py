"""The co-simulation master, its command-line interface and the jobs it runs (docs/architecture.md).

The Python API: `cosim.simulate`, `cosim.compare`, `cosim.margins` (cosim/api.py, docs/master.md).
"""

from plant_fmu import __version__  # one version for the package and every FMU it builds

API = ("InputError", "Simulation", "simulate", "compare", "margins")
__all__ = ["__version__", *API]


def __getattr__(name: str):
    """The API's names, imported on first use: a process that only runs a campaign's run or the command line
    does not pay for importing every job."""
    if name in API:
        from . import api  # heavy: imported on use (every job and its imports)

        return getattr(api, name)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
