"""The exceptions every layer of the master raises for input it cannot use (the API exports them as cosim.Error...)."""

from __future__ import annotations


class Error(Exception):
    """Anything this tool refuses or cannot do, as one line that names what is at fault."""


class ConfigError(Error, ValueError):
    """The system, a scenario or an FMU does not fit: names the file, FMU and variable at fault."""
