"""Work run in a child process, so that a crash, a hang or a module clash costs that work only."""

from __future__ import annotations

import subprocess
from dataclasses import dataclass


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
              env: dict[str, str] | None = None) -> Child:
    """Run cmd to its end or to the time limit, capturing its output."""
    try:
        proc = subprocess.run(cmd, input=input, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return Child(None, "", "", timeout)
    return Child(proc.returncode, proc.stdout, proc.stderr, timeout)
