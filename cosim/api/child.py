"""Where an API call's work runs: a child process, forked from the caller or from a warm server.

Every call that simulates runs in a process of its own, so that the caller keeps nothing of it: no
thread (Dask's), no process, no FMU loaded, and a script without an `if __name__ == "__main__":`
guard works (the child's `__main__` is blank, so a process Dask spawns does not run the script again).

- A caller with one thread (a plain script) is forked: the child has every module the caller had.
- A caller with threads (a Jupyter kernel, a GUI) cannot be forked safely (a lock another thread holds
  stays held in the child). Its calls go to a server, started once (`python -m cosim.api.server`) in a
  session of its own while it has one thread, which forks one child per call. The first call pays for
  the server's start; the next ones cost what a forked call costs.

The child sends frames back over a socket: progress, one-line notes, then the value or the exception.
Ctrl-C in the caller (SIGINT, which is also how a Jupyter kernel is interrupted) is passed to the child,
which stops at its next communication point as the command line does and sends what it has; the call
then raises `RunInterrupted` with that value as `partial`. A second Ctrl-C aborts the child (it leaves
its files as they are), a third kills it.
"""

from __future__ import annotations

import atexit
import importlib
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import types
from pathlib import Path
from typing import Any, Callable

from ..engine.interrupt import INTERRUPT, Interrupted
from ..engine.errors import Error
from ..engine.supervisor import die_with
from .errors import RunInterrupted, in_api_terms

HEADER = struct.Struct("!Q")
PROGRESS_EVERY_S = 0.1  # the child sends at most ten progress frames a second


# -- frames --------------------------------------------------------------------------------------------------

def send(sock: socket.socket, message: tuple) -> None:
    """One frame: its length, then the pickled message."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(HEADER.pack(len(data)) + data)


def _read_exactly(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(min(n - len(buf), 1 << 20))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def receive(sock: socket.socket) -> tuple | None:
    """The next frame's message, or None at the end of the stream (the other side is gone)."""
    head = _read_exactly(sock, HEADER.size)
    if head is None:
        return None
    data = _read_exactly(sock, HEADER.unpack(head)[0])
    return None if data is None else pickle.loads(data)


# -- in the child --------------------------------------------------------------------------------------------

class Reporter:
    """What the work in the child is given to report with: `progress(done, total, note)` and `say(line)`."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self._last = sock, 0.0

    def progress(self, done: float, total: float, note: str = "") -> None:
        now = time.monotonic()
        if now - self._last >= PROGRESS_EVERY_S or done >= total:
            self._last = now
            send(self.sock, ("progress", float(done), float(total), str(note)))

    def say(self, line: str) -> None:
        send(self.sock, ("say", str(line)))


def run_work(sock: socket.socket, target: str, kwargs: dict) -> None:
    """In the child: run `target` ('module:function') with kwargs and a Reporter, and send how it ended."""
    os.setpgid(0, 0)  # a terminal's Ctrl-C reaches the caller, which passes it on once
    # A blank __main__: the caller's script is not run again by a process Dask or multiprocessing spawns.
    sys.modules["__main__"] = types.ModuleType("__main__")
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    INTERRUPT.install()  # SIGINT: stop at the next communication point; a second: abort, files kept
    try:
        module, name = target.split(":")
        fn = getattr(importlib.import_module(module), name)
        value = fn(Reporter(sock), **kwargs)
        send(sock, ("value", value, INTERRUPT.requested))
    except (KeyboardInterrupt, Interrupted) as exc:
        send(sock, ("interrupted", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - the caller raises it; this process only reports
        text = traceback.format_exc()
        try:
            send(sock, ("raise", exc, text))
        except Exception:  # an exception that does not pickle: its type and text
            send(sock, ("raise", RuntimeError(f"{type(exc).__name__}: {exc}"), text))
    finally:
        sys.stdout.flush()
        sys.stderr.flush()


def fork_child(sock: socket.socket, target: str, kwargs: dict, parent: int) -> int:
    """Fork a child that runs the work and reports on `sock`; its pid (in this process)."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        code = 0
        try:
            die_with(parent)
            run_work(sock, target, kwargs)
        except BaseException:  # noqa: BLE001 - nothing of the caller's may run in this process
            code = 1
        finally:
            os._exit(code)
    try:
        os.setpgid(pid, pid)
    except OSError:
        pass  # the child did it first, or is gone
    return pid


# -- in the caller -------------------------------------------------------------------------------------------

class _Server:
    """The warm server of a process with threads: one per process, started on the first call that needs it."""

    def __init__(self) -> None:
        ours, theirs = socket.socketpair()
        self.sock = ours
        # The server is this interpreter with this environment, in a session of its own: a terminal's Ctrl-C
        # does not reach it, and it ends when this process does (its socket closes, and PDEATHSIG).
        self.proc = subprocess.Popen([sys.executable, "-m", "cosim.api.server", str(theirs.fileno()), str(os.getpid())],
                                     pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL,
                                     start_new_session=True, close_fds=True)
        theirs.close()
        self.lock = threading.Lock()  # one call at a time: calls from several threads run one after another

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        try:
            self.sock.close()
        finally:
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


_SERVER: list[_Server] = []  # the process's server, once started (a list: no `global` rebinding)
_FORK_LOCK = threading.Lock()


def _server() -> _Server:
    if _SERVER and not _SERVER[0].alive():
        _SERVER.pop().close()
    if not _SERVER:
        _SERVER.append(_Server())
    return _SERVER[0]


def shutdown() -> None:
    """End the warm server, if this process started one (it also ends by itself when this process does)."""
    while _SERVER:
        _SERVER.pop().close()


atexit.register(shutdown)


def must_use_server() -> bool:
    """Whether this process has threads other than the calling one (a Jupyter kernel has several)."""
    return threading.active_count() > 1


def call(target: str, kwargs: dict, bar=None, note: Callable[[str], None] | None = None) -> Any:
    """Run `target` ('module:function', called as fn(reporter, **kwargs)) in a child and return its value.

    bar(done, total, note): progress; note(line): the child's one-line notes. Raises what the work raised
    (ConfigError, InputError in the API's own terms), or RunInterrupted after Ctrl-C with what it had."""
    if must_use_server():
        server = _server()
        with server.lock:
            return _converse(server.sock, None, target, kwargs, bar, note, via_server=True)
    importlib.import_module(target.split(":")[0])  # once here, not in every forked child
    a, b = socket.socketpair()
    with _FORK_LOCK:
        try:
            pid = fork_child(b, target, kwargs, os.getpid())
        finally:
            b.close()
    try:
        return _converse(a, pid, target, kwargs, bar, note, via_server=False)
    finally:
        a.close()
        _reap(pid)


def _reap(pid: int) -> None:
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


class _CtrlC:
    """While a call waits: SIGINT goes to the child (once per press) instead of raising here."""

    def __init__(self, say: bool) -> None:
        self.pid: int | None = None
        self.presses = 0
        self.say = say  # the child's own line is not seen (a server's child): say it here
        self._previous = None

    def __enter__(self) -> "_CtrlC":
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)

    def _handle(self, signum, frame) -> None:
        self.presses += 1
        if self.say and self.presses == 1:
            sys.stderr.write("hfv-cosim: Ctrl-C: stopping at the next communication point (press it again to "
                             "abort at once)\n")
            sys.stderr.flush()
        self.forward()

    def forward(self) -> None:
        if self.pid is None or self.presses == 0:
            return
        try:
            if self.presses >= 3:
                os.killpg(self.pid, signal.SIGKILL)
            else:
                os.kill(self.pid, signal.SIGINT)
        except (ProcessLookupError, PermissionError):
            pass


def _converse(sock: socket.socket, pid: int | None, target: str, kwargs: dict, bar, note, via_server: bool):
    """Send the work (to a server), relay the child's frames and turn its ending into a value or an exception."""
    with _CtrlC(say=via_server) as ctrl_c:
        ctrl_c.pid = pid
        if via_server:
            output = tempfile.NamedTemporaryFile(prefix="hfv-cosim-call-", suffix=".log", delete=False)
            output.close()
            send(sock, ("call", target, kwargs, output.name, os.getcwd(), dict(os.environ)))
        try:
            ending = None
            while True:
                message = receive(sock)
                if message is None:
                    break
                kind = message[0]
                if kind == "pid":
                    ctrl_c.pid = message[1]
                    ctrl_c.forward()  # a Ctrl-C before the child existed
                elif kind == "progress":
                    if bar is not None:
                        bar(*message[1:])
                elif kind == "say":
                    (note or _stderr_line)(message[1])
                elif kind == "exit":  # a server's: its child has ended
                    if ending is None:
                        ending = ("died", message[1])
                    break
                else:
                    ending = message
                    if not via_server:
                        break
        finally:
            if via_server:
                _echo(Path(output.name))
    return _outcome(ending, ctrl_c.presses, target)


def _stderr_line(line: str) -> None:
    sys.stderr.write(f"hfv-cosim: {line}\n")
    sys.stderr.flush()


def _echo(path: Path) -> None:
    """What a server's child printed (an FMU's own output, a build's note), shown here after the call."""
    try:
        text = path.read_text(errors="replace")
        path.unlink()
    except OSError:
        return
    if text.strip():
        sys.stderr.write(text if text.endswith("\n") else text + "\n")
        sys.stderr.flush()


def _outcome(ending: tuple | None, presses: int, target: str):
    if ending is None or ending[0] == "died":
        how = _died(ending[1] if ending else None)
        if presses:
            raise RunInterrupted(f"interrupted: the call's process {how} before it had sent what it had", None)
        raise Error(f"the process running {target.split(':')[-1]} {how}; its FMUs' own process, if it had "
                    "started one, was supervised, this one was not")
    kind = ending[0]
    if kind == "value":
        value, interrupted = ending[1], ending[2]
        if interrupted or presses:
            raise RunInterrupted("interrupted: the partial result is in the exception's `partial`", value)
        return value
    if kind == "interrupted":
        raise RunInterrupted(ending[1] or "interrupted before anything was simulated", None)
    exc, text = ending[1], ending[2]
    raise in_api_terms(exc, text)


def _died(status: int | None) -> str:
    if status is None:
        return "ended without a word"
    if os.WIFSIGNALED(status):
        return f"was killed by {signal.Signals(os.WTERMSIG(status)).name}"
    return f"ended with exit code {os.WEXITSTATUS(status) if os.WIFEXITED(status) else status}"
