"""The warm server of an API caller with threads (cosim/api/child.py): forks one child per call.

Started as `python -m cosim.api.server FD` with one thread, it imports the jobs' modules once, then
waits on its control socket. Each call arrives as one end of a socket of its own (passed with
SCM_RIGHTS); a forked child reads the request from it (target, kwargs, scratch, log, cwd, environ),
sends ('pid', pid) and does the work there. Once the child has ended, the server sends ('exit', wait
status) on the same socket (the caller has its answer by then, unless the child died). Calls run side
by side. When the control socket closes (the caller ended, or shut the server down) the server kills
what is left of its calls' process groups and ends.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import sys

from ..engine.supervisor import die_with
from .child import receive, run_work, send

# What every call needs, imported before the first fork so that no child pays for it.
PRELOAD = ("numpy", "fmpy", "cosim.jobs.run", "cosim.jobs.compare", "cosim.api.work")
REAP_EVERY_S = 0.05


def _child(call: socket.socket, server: int) -> None:
    """A call's process: the request, then the work, in the caller's folder and environment of now."""
    code = 0
    try:
        die_with(server)
        request = receive(call)
        if request is None:
            return
        target, kwargs, scratch, log, cwd, env = request
        with open(log, "w") as out:  # what the work prints, shown by the caller after the call
            os.dup2(out.fileno(), 1)
            os.dup2(out.fileno(), 2)
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(env)
        send(call, ("pid", os.getpid()))
        run_work(call, (target, kwargs, scratch))
    except BaseException:  # noqa: BLE001 - the server's loop must not run in this process
        code = 1
    finally:
        os._exit(code)


def serve(fd: int) -> None:
    """The server's loop, until its control socket closes."""
    control = socket.socket(fileno=fd)
    for name in PRELOAD:
        __import__(name)
    calls: dict[int, socket.socket] = {}
    try:
        while True:
            ready, _, _ = select.select([control], [], [], REAP_EVERY_S if calls else None)
            if ready:
                try:
                    data, fds, _, _ = socket.recv_fds(control, 1, 1)
                except OSError:
                    data, fds = b"", []
                if not data:
                    return
                for extra in fds[1:]:
                    os.close(extra)
                if fds:
                    call = socket.socket(fileno=fds[0])
                    pid = os.fork()
                    if pid == 0:
                        control.close()
                        for other in calls.values():  # the other calls' sockets are theirs alone
                            other.close()
                        _child(call, os.getppid())
                    try:
                        os.setpgid(pid, pid)
                    except OSError:
                        pass
                    calls[pid] = call
            _reap(calls)
    finally:
        for pid, call in calls.items():
            try:
                os.killpg(pid, signal.SIGKILL)
            except OSError:
                pass
            call.close()
        for pid in calls:
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass


def _reap(calls: dict[int, socket.socket]) -> None:
    """The calls whose process has ended: their exit status sent, their socket closed."""
    for pid in list(calls):
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            call = calls.pop(pid)
            try:
                send(call, ("exit", status))
            except OSError:
                pass  # the caller has its answer and is gone
            call.close()


if __name__ == "__main__":
    serve(int(sys.argv[1]))
