"""Where an API call's work runs: a child process, forked from the caller or from a warm server.

Every call that simulates runs in a process of its own, so that the caller keeps nothing of it: no
thread (Dask's), no process, no FMU loaded, and a script without an `if __name__ == "__main__":`
guard works (the child's `__main__` is blank, so a process Dask spawns does not run the script again).

- A caller with one thread (a plain script) is forked: the child has every module the caller had.
- A caller with threads (a Jupyter kernel, a GUI) cannot be forked safely (a lock another thread holds
  stays held in the child). Its calls go to a server, started once (`python -m cosim.api.server`) in a
  session of its own, which forks one child per call. The first call pays for the server's start; the
  next ones cost what a forked call costs.

Each call has a socket of its own (to a server, its end is passed over the server's control socket):
the child sends frames on it, progress, one-line notes, then the value or the exception; a call that
fails halfway leaves nothing for the next one. Ctrl-C in the caller (SIGINT, which is also how a
Jupyter kernel is interrupted) is passed to the child, once per press: the first stops its run at the
next communication point as the command line does, and the call raises `RunInterrupted` with what it
had as `partial`; the second aborts it (its files as they are); the third kills its process group.
The caller makes the scratch folder of a call without out_dir and removes it, however the child ended.
"""

from __future__ import annotations

import atexit
import importlib
import os
import pickle
import shutil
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

from ..engine.errors import Error
from ..engine.interrupt import INTERRUPT, Interrupted
from ..engine.supervisor import die_with
from .errors import InputError, RunInterrupted, in_api_terms
from .progress import bar

HEADER = struct.Struct("!Q")
PROGRESS_EVERY_S = 0.1  # the child sends at most ten progress frames a second


# -- frames --------------------------------------------------------------------------------------------------

def send(sock: socket.socket, message: tuple) -> None:
    """One frame: its length, then the pickled message (sent as they are: a big result is not copied again)."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(HEADER.pack(len(data)))
    sock.sendall(data)


def _read_exactly(sock: socket.socket, n: int) -> bytearray | None:
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        chunk = sock.recv_into(view[got:], min(n - got, 1 << 24))
        if not chunk:
            return None
        got += chunk
    return buf


def receive(sock: socket.socket) -> tuple | None:
    """The next frame's message, or None at the end of the stream (the other side is gone)."""
    head = _read_exactly(sock, HEADER.size)
    if head is None:
        return None
    data = _read_exactly(sock, HEADER.unpack(head)[0])
    return None if data is None else pickle.loads(data)


# -- in the child --------------------------------------------------------------------------------------------

class Reporter:
    """What the work in the child is given: `progress(done, total, note)`, `say(line)` and `scratch`, the
    folder of a call that keeps no files (made and removed by the caller)."""

    def __init__(self, sock: socket.socket, scratch: str) -> None:
        self.sock, self.scratch, self._last = sock, Path(scratch), 0.0

    def progress(self, done: float, total: float, note: str = "") -> None:
        now = time.monotonic()
        if now - self._last >= PROGRESS_EVERY_S or done >= total:
            self._last = now
            send(self.sock, ("progress", float(done), float(total), str(note)))

    def say(self, line: str) -> None:
        send(self.sock, ("say", str(line)))


def run_work(sock: socket.socket, request: tuple) -> None:
    """In the child: run the request's target ('module:function') with its kwargs and a Reporter, and send
    how it ended."""
    os.setpgid(0, 0)  # a terminal's Ctrl-C reaches the caller, which passes it on once
    # A blank __main__: the caller's script is not run again by a process Dask or multiprocessing spawns.
    sys.modules["__main__"] = types.ModuleType("__main__")
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    INTERRUPT.install()  # SIGINT: stop at the next communication point; a second: abort, files kept
    target, kwargs, scratch = request
    try:
        module, name = target.split(":")
        fn = getattr(importlib.import_module(module), name)
        value = fn(Reporter(sock, scratch), **kwargs)
        message = ("value", value, INTERRUPT.requested)
    except (KeyboardInterrupt, Interrupted) as exc:
        message = ("interrupted", str(exc))
    except BaseException as exc:  # noqa: BLE001 - the caller raises it; this process only reports
        message = ("raise", _passable(exc), traceback.format_exc())
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        send(sock, message)
    except Exception as exc:  # noqa: BLE001 - a value that does not pickle: the call's failure, said
        send(sock, ("raise", Error(f"the result could not be passed back: {type(exc).__name__}: {exc}"), ""))


def _passable(exc: BaseException) -> BaseException:
    """The exception, or where it would not survive the trip (it does not pickle, or not back), its type and
    text as a RuntimeError."""
    try:
        pickle.loads(pickle.dumps(exc, protocol=pickle.HIGHEST_PROTOCOL))
        return exc
    except Exception:  # noqa: BLE001 - any failure of the round trip
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def child_main(sock: socket.socket, request: tuple, parent: int) -> None:
    """The forked child's life: die with `parent`, do the work, end without running the parent's exit code."""
    code = 0
    try:
        die_with(parent)
        run_work(sock, request)
    except BaseException:  # noqa: BLE001 - nothing of the parent's may run in this process
        code = 1
    finally:
        os._exit(code)


# -- in the caller -------------------------------------------------------------------------------------------

class _Server:
    """The warm server of a process with threads: one per process, started on the first call that needs it."""

    def __init__(self) -> None:
        ours, theirs = socket.socketpair()
        self.control = ours
        # The server is this interpreter with this environment, in a session of its own (a terminal's Ctrl-C
        # does not reach it). It ends, and ends its calls' processes, when its control socket closes: when
        # this process ends, or at shutdown().
        self.proc = subprocess.Popen([sys.executable, "-m", "cosim.api.server", str(theirs.fileno())],
                                     pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL,
                                     start_new_session=True, close_fds=True)
        theirs.close()
        self.lock = threading.Lock()  # one sender at a time on the control socket

    def alive(self) -> bool:
        return self.proc.poll() is None

    def start(self, call_end: socket.socket) -> None:
        """Hand the server one end of a call's socket."""
        with self.lock:
            socket.send_fds(self.control, [b"C"], [call_end.fileno()])

    def close(self) -> None:
        try:
            self.control.close()
        finally:
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


_SERVER: list[_Server] = []  # the process's server, once started (a list: no `global` rebinding)
_SERVER_LOCK = threading.Lock()
_FORK_LOCK = threading.Lock()


def _server() -> _Server:
    with _SERVER_LOCK:
        if _SERVER and not _SERVER[0].alive():
            _SERVER.pop().close()
        if not _SERVER:
            _SERVER.append(_Server())
        return _SERVER[0]


def shutdown() -> None:
    """End the warm server, if this process started one (it also ends when this process does)."""
    with _SERVER_LOCK:
        while _SERVER:
            _SERVER.pop().close()


atexit.register(shutdown)


def must_use_server() -> bool:
    """Whether this process has Python threads other than the calling one (a Jupyter kernel has several)."""
    return threading.active_count() > 1


def _picklable(kwargs: dict) -> None:
    """What goes to a server is pickled: an argument that cannot be is refused here, by name."""
    for name, value in kwargs.items():
        try:
            pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - any failure to pickle is the argument's
            raise InputError(f"{name}: {value!r} cannot be passed to the call's process ({exc})") from None


def shown_call(target: str, kwargs: dict, progress: bool | None, label: str, unit: str = "") -> Any:
    """`call` with a progress bar labelled `label` (see progress.wanted for when it is drawn)."""
    drawn, note, close = bar(progress, label, unit)
    try:
        return call(target, kwargs, drawn, note)
    finally:
        close()


def call(target: str, kwargs: dict, bar=None, note: Callable[[str], None] | None = None) -> Any:
    """Run `target` ('module:function', called as fn(reporter, **kwargs)) in a child and return its value.

    bar(done, total, note): progress; note(line): the child's one-line notes. Raises what the work raised
    (ConfigError, InputError in the API's own terms), or RunInterrupted after Ctrl-C with what it had."""
    _picklable(kwargs)
    scratch = tempfile.mkdtemp(prefix="hfv-cosim-api-")
    try:
        return _call(target, kwargs, scratch, bar, note)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _call(target: str, kwargs: dict, scratch: str, bar, note) -> Any:
    request = (target, kwargs, scratch)
    ours, theirs = socket.socketpair()
    try:
        if must_use_server():
            log = Path(scratch) / "output.log"
            try:
                _server().start(theirs)
                theirs.close()
                send(ours, (*request, str(log), os.getcwd(), dict(os.environ)))
            except OSError as exc:
                raise Error(f"the API's server could not take the call ({exc}); cosim.shutdown() starts a new "
                            "one on the next call") from None
            try:
                return _converse(ours, None, target, bar, note, via_server=True)
            finally:
                _echo(log)
        importlib.import_module(target.split(":")[0])  # once here, not in every forked child
        with _FORK_LOCK:
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                ours.close()
                child_main(theirs, request, os.getppid())
            try:
                os.setpgid(pid, pid)
            except OSError:
                pass  # the child did it first, or is gone
        theirs.close()
        try:
            return _converse(ours, pid, target, bar, note, via_server=False)
        finally:
            _reap(pid)
    finally:
        ours.close()
        theirs.close()


def _reap(pid: int) -> None:
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


class _CtrlC:
    """While a call waits: each SIGINT goes to the child (one signal per press) instead of raising here."""

    def __init__(self, say: bool) -> None:
        self.pid: int | None = None
        self.presses = 0
        self.forwarded = 0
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
        """Every press not passed on yet: SIGINT for the first two, SIGKILL to the process group for the third."""
        if self.pid is None:
            return
        while self.forwarded < self.presses:
            self.forwarded += 1
            try:
                if self.forwarded >= 3:
                    os.killpg(self.pid, signal.SIGKILL)
                else:
                    os.kill(self.pid, signal.SIGINT)
            except (ProcessLookupError, PermissionError):
                pass


def _converse(sock: socket.socket, pid: int | None, target: str, bar, note, via_server: bool):
    """Relay the child's frames and turn its ending into a value or an exception."""
    with _CtrlC(say=via_server) as ctrl_c:
        ctrl_c.pid = pid
        ctrl_c.forward()
        ending = None
        while ending is None:
            try:
                message = receive(sock)
            except Exception as exc:  # noqa: BLE001 - a frame that does not unpickle: the call's failure
                raise Error(f"the result of {target.split(':')[-1]} could not be read back: "
                            f"{type(exc).__name__}: {exc}") from None
            if message is None:
                break
            kind = message[0]
            if kind == "pid":
                ctrl_c.pid = message[1]
                ctrl_c.forward()  # the presses before the child existed
            elif kind == "progress":
                if bar is not None:
                    bar(*message[1:])
            elif kind == "say":
                (note or _stderr_line)(message[1])
            elif kind == "exit":  # a server's: its child ended without a word
                ending = ("died", message[1])
            else:
                ending = message
    return _outcome(ending, ctrl_c.presses, target)


def _stderr_line(line: str) -> None:
    sys.stderr.write(f"hfv-cosim: {line}\n")
    sys.stderr.flush()


def _echo(path: Path) -> None:
    """What a server's child printed (an FMU's own output, a build's note), shown here after the call."""
    try:
        text = path.read_text(errors="replace")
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
