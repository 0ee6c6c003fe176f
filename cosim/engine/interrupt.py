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

SIGTERM and SIGHUP (what a CI job's time limit or cancellation, `timeout`, `kill` and a
closed terminal send) stop a command the same way, without the Ctrl-C line: `signal`
says which arrived first, `terminated` whether it was one of those two, and a command
that stops for one exits 128 + its number (143, 129; README's exit codes). What sends
SIGTERM sends SIGKILL a few seconds later, so a command that has not ended
`TERM_DEADLINE_SECONDS` after it aborts as on a second Ctrl-C (a build of an FMU, a
cluster that is slow to close, ...).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from typing import Callable


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # what stops a command at its next safe point
TERM_DEADLINE_SECONDS = 1.6  # after SIGTERM or SIGHUP, the command is over within 2 s, cleanly or by abort


class Interrupted(Exception):
    """Ctrl-C (or SIGTERM, SIGHUP) arrived before anything was simulated."""


def signal_label(number: int | None) -> str:
    """'Ctrl-C' for SIGINT (or a stop asked without a signal), else the signal's name ('SIGTERM')."""
    return "Ctrl-C" if number in (None, signal.SIGINT) else signal.Signals(number).name


class Interrupt:
    """The SIGINT flag of one command (a no-op unless installed)."""

    def __init__(self, quiet: bool = False) -> None:
        # A supervised child's: its parent has said it already, and aborts it (SIGKILL) on a second press,
        # so every SIGINT here only asks the run to stop at its next communication point.
        self.quiet = quiet
        self.requested = False
        self.presses = 0
        self.signal: int | None = None  # the first of STOP_SIGNALS that arrived
        self.abort_cause = ""  # why the command aborts: 'by a second Ctrl-C', '1.6 s after SIGTERM, not done'
        self._term = threading.Event()  # set by a SIGTERM or SIGHUP (or uninstall): the deadline's watch wakes
        self._watch: threading.Thread | None = None
        self._on_request: list[Callable[[], None]] = []
        self._on_abort: list[Callable[[], None]] = []
        self._on_signal: list[Callable[[int], None]] = []
        self._previous: dict[int, object] = {}

    @property
    def terminated(self) -> bool:
        """Whether the stop was asked by SIGTERM or SIGHUP (from outside), not by Ctrl-C."""
        return self.signal in (signal.SIGTERM, signal.SIGHUP)

    def exit_code(self, default: int) -> int:
        """The exit code of a command that stopped for this interrupt: 128 + the signal for SIGTERM and SIGHUP."""
        return 128 + self.signal if self.terminated else default

    def install(self, outside: bool = False) -> "Interrupt":
        """Take SIGINT over for a new command, and with `outside` (the command line's) SIGTERM and SIGHUP too
        (main thread only; elsewhere the defaults stay). A library caller's process and a supervised child keep
        the default of SIGTERM and SIGHUP: sent to a child from outside, they end it, and its supervisor says so."""
        self.requested, self.presses, self.signal = False, 0, None
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS if outside else (signal.SIGINT,):
                self._previous[sig] = signal.signal(sig, self._handle)
            if outside:
                self._term = threading.Event()
                self._watch = threading.Thread(target=self._deadline, args=(self._term,), daemon=True,
                                               name="hfv-cosim-term-deadline")
                self._watch.start()
        return self

    def uninstall(self) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}
        if self._watch is not None:  # the command is over: its deadline's watch ends (unless it is counting)
            self._term.set()
            if not self.terminated:
                self._watch.join()
            self._watch = None

    def on_signal(self, fn: Callable[[int], None]) -> Callable[[int], None]:
        """fn(signal number) runs at every signal that arrives, before the request and abort callbacks."""
        self._on_signal.append(fn)
        return fn

    def on_request(self, fn: Callable[[], None]) -> Callable[[], None]:
        self._on_request.append(fn)
        return fn

    def on_abort(self, fn: Callable[[], None]) -> Callable[[], None]:
        self._on_abort.append(fn)
        return fn

    def forget(self, fn: Callable[[], None]) -> None:
        """Drop fn from both lists."""
        for lst in (self._on_request, self._on_abort, self._on_signal):
            while fn in lst:
                lst.remove(fn)

    def check(self, where: str) -> None:
        """Raise Interrupted if Ctrl-C was pressed (call only where nothing has been simulated yet)."""
        if self.requested:
            raise Interrupted(f"{self.stopped()} {where}; nothing was simulated")

    def stopped(self) -> str:
        """'interrupted' (Ctrl-C) or 'terminated by SIGTERM', for messages."""
        return f"terminated by {signal_label(self.signal)}" if self.terminated else "interrupted"

    def _handle(self, signum, frame) -> None:
        self.presses += 1
        if self.signal is None:
            self.signal = signum
        for fn in list(self._on_signal):
            fn(signum)
        if self.quiet:
            self.requested = True
            return
        if not self.requested:
            self.requested = True
            if signum == signal.SIGINT:  # a person at a terminal; a signal from outside gets the command's one line
                sys.stderr.write("\nhfv-cosim: Ctrl-C: stopping at the next communication point "
                                 "(press it again to abort at once)\n")
                sys.stderr.flush()
            else:  # the deadline's watch (started at install: a handler must not start a thread) counts from now
                self._term.set()
            for fn in list(self._on_request):
                fn()
            return
        self._abort(f"by a second {signal_label(signum)}")

    def _deadline(self, woken: threading.Event) -> None:
        """The watch of a command that takes SIGTERM and SIGHUP: TERM_DEADLINE_SECONDS after one, abort."""
        woken.wait()
        if not self.terminated:  # uninstalled: the command ended without one
            return
        time.sleep(TERM_DEADLINE_SECONDS)
        self._abort(f"{TERM_DEADLINE_SECONDS:g} s after {signal_label(self.signal)}, not done")

    def _abort(self, cause: str) -> None:
        """Run the abort callbacks (which leave readable files), say so in one line and end the process now."""
        self.abort_cause = cause
        for fn in list(self._on_abort):
            try:
                fn()
            except Exception:  # an abort leaves what it can
                pass
        sys.stderr.write(f"hfv-cosim: aborted {cause}; partial files are kept\n")
        sys.stderr.flush()
        os._exit(self.exit_code(1))


INTERRUPT = Interrupt()  # the command line's; library callers may pass their own to Master.run
