"""The co-simulation master, its command-line interface and the jobs it runs (docs/architecture.md)."""

from plant_fmu import __version__  # one version for the package and every FMU it builds

__all__ = ["__version__"]
