"""The Python API, for notebooks and scripts: every command of `hfv-cosim` as a function (docs/master.md).

    import cosim
    sim = cosim.simulate("nominal", "sacd", stop_time=20)
    sim.status, sim.metrics["rms_V"], sim["plant.V"], sim.units["plant.V"]

Each function checks its arguments before anything runs and raises `InputError` (under `cosim.Error`)
with a one-line message naming the argument. The work runs in a process of its own (cosim/api/child.py):
a crashing FMU ends the run with a status saying so, not the caller; Ctrl-C raises `RunInterrupted`,
a KeyboardInterrupt whose `partial` holds what had been computed.
"""

from ..engine.errors import ConfigError, Error
from .checks import check_controller, gate
from .child import shutdown
from .errors import BuildError, InputError, RunInterrupted
from .files import build, controllers, export_ssp, scenarios
from .results import ContractCheck, Gate, Simulation, Verdict
from .runs import compare, simulate
from .studies import campaign, margins

__all__ = ["simulate", "compare", "margins", "campaign", "gate", "check_controller", "export_ssp", "build",
           "scenarios", "controllers", "shutdown", "Simulation", "Gate", "Verdict", "ContractCheck",
           "Error", "ConfigError", "InputError", "BuildError", "RunInterrupted"]
