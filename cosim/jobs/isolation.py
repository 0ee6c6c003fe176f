"""Work run in a child process, so that a crash, a hang or a module clash costs that work only."""

from __future__ import annotations

import signal
import subprocess
from dataclasses import dataclass

from ..engine.interrupt import Interrupt


@dataclass
class Child:
    """How a child process ended: its exit code (None: killed after the time limit) and output."""

    returncode: int | None
    stdout: str
    stderr: str
    timeout: float | None

    def failure(self) -> tuple[str, str]:
        """(status, reason) of a child that did not deliver: it hung, died of a signal, or failed."""
        if self.returncode is None:
            return "timeout", f"no result after {self.timeout:g} s (hung or too slow)"
        if self.returncode < 0:
            return "crashed", f"the run's process died of signal {-self.returncode}"
        lines = self.stderr.strip().splitlines()
        return "error", lines[-1] if lines else f"exit code {self.returncode}"


def run_child(cmd: list[str], input: str | None = None, timeout: float | None = None,
              env: dict[str, str] | None = None, interrupt: Interrupt | None = None) -> Child:
    """Run cmd to its end or to the time limit, capturing its output.

    The child has a session of its own, so a terminal's Ctrl-C reaches only this process;
    with `interrupt`, a Ctrl-C here is passed on to the child (a `hfv-cosim run` then stops
    at its next communication point and writes its files), and a second one too.
    """
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)

    def forward() -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)

    if interrupt is not None:
        interrupt.on_request(forward)
        interrupt.on_abort(forward)
        if interrupt.requested:
            forward()
    try:
        out, err = proc.communicate(input, timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return Child(None, out, err, timeout)
    finally:
        if interrupt is not None:
            interrupt.forget(forward)
    return Child(proc.returncode, out, err, timeout)
