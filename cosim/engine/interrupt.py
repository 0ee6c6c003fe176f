"""Ctrl-C owned by the master: a flag, never an exception inside an FMU's code.

Python turns SIGINT into a KeyboardInterrupt raised in whatever Python code runs
at that moment, and while FMUs step that is often a Python FMU's `do_step`: the
FMU then returns Fatal and its interpreter state is damaged. While `hfv-cosim`
runs, SIGINT instead sets `Interrupt.requested`:
- the master's loop stops at the next communication point, and the command
  writes its files and exits 1;
- before stepping, `check` raises `Interrupted` at the next safe point
  (between FMU builds, instantiations);
- callbacks registered with `on_request` run too (compare forwards the signal
  to its child runs);
- a second Ctrl-C runs the `on_abort` callbacks (which leave readable files)
  and ends the process at once, exit 1.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Callable


class Interrupted(Exception):
    """Ctrl-C arrived before anything was simulated."""


class Interrupt:
    """The SIGINT flag of one command (a no-op unless installed)."""

    def __init__(self, quiet: bool = False) -> None:
        # A supervised child's: its parent has said it already, and aborts it (SIGKILL) on a second press,
        # so every SIGINT here only asks the run to stop at its next communication point.
        self.quiet = quiet
        self.requested = False
        self.presses = 0
        self._on_request: list[Callable[[], None]] = []
        self._on_abort: list[Callable[[], None]] = []
        self._previous = None

    def install(self) -> "Interrupt":
        """Take SIGINT over for a new command (main thread only; elsewhere the default stays)."""
        self.requested, self.presses = False, 0
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def uninstall(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def on_request(self, fn: Callable[[], None]) -> Callable[[], None]:
        self._on_request.append(fn)
        return fn

    def on_abort(self, fn: Callable[[], None]) -> Callable[[], None]:
        self._on_abort.append(fn)
        return fn

    def forget(self, fn: Callable[[], None]) -> None:
        """Drop fn from both lists."""
        for lst in (self._on_request, self._on_abort):
            while fn in lst:
                lst.remove(fn)

    def check(self, where: str) -> None:
        """Raise Interrupted if Ctrl-C was pressed (call only where nothing has been simulated yet)."""
        if self.requested:
            raise Interrupted(f"interrupted {where}; nothing was simulated")

    def _handle(self, signum, frame) -> None:
        self.presses += 1
        if self.quiet:
            self.requested = True
            return
        if not self.requested:
            self.requested = True
            sys.stderr.write("\nhfv-cosim: Ctrl-C: stopping at the next communication point "
                             "(press it again to abort at once)\n")
            sys.stderr.flush()
            for fn in list(self._on_request):
                fn()
            return
        for fn in list(self._on_abort):
            try:
                fn()
            except Exception:  # an abort leaves what it can
                pass
        sys.stderr.write("hfv-cosim: aborted by a second Ctrl-C; partial files are kept\n")
        sys.stderr.flush()
        os._exit(1)


INTERRUPT = Interrupt()  # the command line's; library callers may pass their own to Master.run
