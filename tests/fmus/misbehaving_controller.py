"""Template of the test controller FMUs that misbehave on purpose (conftest.test_fmu builds them).

MODE, from FAULT_TIME on (0.5 s for the first four, 0.2 s for the others):
- "crash" aborts its process; "discard" refuses to go on; "hang" sleeps for an hour;
  "half" has no delta_e output (it breaks the contract);
- "segv" reads address 0 in `do_step` (a segmentation fault, as a buggy native call makes);
- "sigbus" reads a memory map past the end of its file (SIGBUS, as a truncated mapped file gives);
- "abort-init" calls abort() while it is instantiated;
- "exit0" ends its process with os._exit(0), mid-run;
- "spin" loops forever inside `do_step`;
- "leak" allocates 8 MB more at every step and keeps it;
- "nan" outputs NaN commands;
- "raise" raises a RuntimeError in `do_step` (an ordinary bug in a Python controller);
- "stall" sleeps 5 ms in one step, the one from FAULT_TIME (a frame that blows its budget once);
- "slow" computes for 3 ms (of CPU time) in every step (a frame that never fits a 2 ms period).
The builder gives each mode its own module and class name, since two Python FMUs with one module
name cannot share a process.
"""

import ctypes
import mmap
import os
import tempfile
import time

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real
from pythonfmu.enums import Fmi2Status

MODE = "crash"
FAULT_TIME = 0.5 if MODE in ("crash", "discard", "hang", "half") else 0.2
STALL_SECONDS = {"stall": 0.005, "slow": 0.003}
INPUTS = ("V", "h", "gamma", "theta", "Q", "V_ref", "V_ref_dot", "h_ref", "h_ref_dot", "h_ref_ddot")


class MisbehavingController(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if MODE == "abort-init" and kwargs["instance_name"] != "dummyInstance":  # not when pythonfmu builds it
            os.abort()
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.Phi, self.delta_e = 0.268061, 0.21892
        for name in ("Phi",) if MODE == "half" else ("Phi", "delta_e"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.hoard = []

    def do_step(self, current_time, step_size):
        if MODE == "slow":  # 3 ms of this thread's CPU time, however often it is preempted
            end = time.thread_time() + STALL_SECONDS["slow"]
            while time.thread_time() < end:
                pass
        if MODE == "stall" and abs(current_time - FAULT_TIME) < 1e-9:
            time.sleep(STALL_SECONDS["stall"])
        if current_time >= FAULT_TIME - 1e-9:
            if MODE == "crash":
                os.abort()  # what a segfaulting native controller does to its host
            if MODE == "hang":
                time.sleep(3600)
            if MODE == "discard":
                self.log("test controller gives up at t = 0.5 s", Fmi2Status.discard)
                return False
            if MODE == "segv":
                ctypes.string_at(0)
            if MODE == "sigbus":
                with tempfile.TemporaryFile() as f:
                    f.truncate(mmap.PAGESIZE)
                    mapped = mmap.mmap(f.fileno(), mmap.PAGESIZE)
                    f.truncate(0)
                    mapped[0]  # the page is no longer backed by the file
            if MODE == "exit0":
                os._exit(0)
            if MODE == "spin":
                while True:
                    pass
            if MODE == "leak":
                self.hoard.append(bytearray(b"x" * (8 << 20)))
            if MODE == "raise":
                raise RuntimeError(f"deliberate failure at t={current_time:.4f}")
            if MODE == "nan":
                self.Phi = self.delta_e = float("nan")
        return True
