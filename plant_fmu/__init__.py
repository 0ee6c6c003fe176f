"""The HFV plant as a native FMI 2.0 FMU: variable table, C sources, builder, trim."""

__version__ = "0.2.0"  # the package version (pyproject reads it from here)
