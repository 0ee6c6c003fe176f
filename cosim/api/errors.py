"""The API's exceptions, and the jobs' messages in the API's own terms (argument names, not options).

    Error                 anything refused or impossible, one line naming what is at fault
      ConfigError         a system, scenario or FMU that does not fit (cosim/engine/errors.py)
        InputError        an argument or an input file that cannot be used
      BuildError          an FMU could not be built
    RunInterrupted        (a KeyboardInterrupt) Ctrl-C during a call; `partial` holds what it had computed
"""

from __future__ import annotations

import re

from plant_fmu.build import BuildError as PlantBuildError
from controller.build import ControllerBuildError

from ..engine.errors import ConfigError, Error
from ..jobs.run_size import FORCE_HINT

# The command line's options whose argument has another name; every other --some-option is some_option.
RENAMED = {"--set": "parameters", "--param": "parameters", "--out": "out_dir", "--channel": "channels",
           "--max-memory": "max_memory_mb", "--static": "static=True", "--force": "force=True"}
_OPTION = re.compile(r"(?<![\w-])--([a-z][a-z0-9-]*)")


class InputError(ConfigError):
    """An argument or an input file that cannot be used: the message names which, in one line."""


class BuildError(Error):
    """An FMU could not be built (the compiler's or pythonfmu's own line says why)."""


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a call. `partial` is what the call had computed when it stopped (a Simulation with
    status 'interrupted', compare's rows so far, ...), or None if nothing had been simulated."""

    def __init__(self, message: str, partial=None) -> None:
        super().__init__(message)
        self.partial = partial


def api_message(text: str) -> str:
    """A job's message with the command line's options as the API's argument names."""
    text = text.replace(FORCE_HINT, "give force=True to run it anyway")
    text = _OPTION.sub(lambda m: RENAMED.get(m.group(0), m.group(1).replace("-", "_")), text)
    return text.replace("parameters: parameters of ", "parameters of ")


def in_api_terms(exc: BaseException, traceback_text: str = "") -> BaseException:
    """The exception to raise in the caller for one a job raised: ours in the API's terms; a build's as
    BuildError; anything else as it was, with the child's traceback attached as a note."""
    if isinstance(exc, InputError):
        return InputError(api_message(str(exc)))
    if isinstance(exc, ConfigError):
        return ConfigError(api_message(str(exc)))
    if isinstance(exc, (PlantBuildError, ControllerBuildError)):
        return BuildError(str(exc))
    if isinstance(exc, Error):
        return type(exc)(api_message(str(exc)))
    if traceback_text and hasattr(exc, "add_note"):
        exc.add_note("in the call's own process:\n" + traceback_text.rstrip())
    return exc
