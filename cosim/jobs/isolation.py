"""Work run in a child process, so that a crash, a hang or a module clash costs that work only."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from dataclasses import dataclass
from typing import Callable

from ..engine.interrupt import Interrupt
from ..engine.supervisor import PARENT_ENV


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
        lines = self.stderr.strip().splitlines()  # the child's one line, without its own "hfv-cosim: error: "
        return "error", lines[-1].removeprefix("hfv-cosim: error: ") if lines else f"exit code {self.returncode}"


def run_child(cmd: list[str], input: str | None = None, timeout: float | None = None,
              env: dict[str, str] | None = None, interrupt: Interrupt | None = None,
              on_line: Callable[[str], None] | None = None) -> Child:
    """Run cmd to its end or to the time limit, capturing its output.

    The child has a session of its own, so a terminal's Ctrl-C reaches only this process;
    with `interrupt`, a Ctrl-C here is passed on to the child (a `hfv-cosim run` then stops
    at its next communication point and writes its files), and a second one too; SIGTERM and
    SIGHUP are passed on as they came. The child ends with this process, however it ends
    (PARENT_ENV). on_line: called with every line of the child's stderr as it comes.
    """
    env = dict(os.environ if env is None else env, **{PARENT_ENV: str(os.getpid())})  # it dies with this process
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, errors="replace", env=env,
                            start_new_session=True)

    def forward() -> None:  # the signal this process got (SIGTERM stops a hung child's run within its grace)
        if proc.poll() is None:
            proc.send_signal(interrupt.signal or signal.SIGINT)

    if interrupt is not None:
        interrupt.on_request(forward)
        interrupt.on_abort(forward)
        if interrupt.requested:
            forward()
    out: list[str] = []
    err: list[str] = []

    def read(stream, into: list[str], tell) -> None:
        for line in stream:
            into.append(line)
            if tell is not None:
                tell(line.rstrip("\n"))

    readers = [threading.Thread(target=read, args=(proc.stdout, out, None), daemon=True),
               threading.Thread(target=read, args=(proc.stderr, err, on_line), daemon=True)]
    for r in readers:
        r.start()
    try:
        if input is not None:
            try:
                proc.stdin.write(input)
                proc.stdin.close()
            except BrokenPipeError:  # it died before reading: its exit code says why
                pass
        try:
            proc.wait(timeout=timeout)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            code = None
        for r in readers:
            r.join()
    finally:
        if interrupt is not None:
            interrupt.forget(forward)
    return Child(code, "".join(out), "".join(err), timeout)
