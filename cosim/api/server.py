"""The warm server of an API caller with threads (cosim/api/child.py): forks one child per call.

Started as `python -m cosim.api.server FD PARENT` with one thread, it imports the jobs' modules once,
then for each ('call', target, kwargs, log, cwd, environ) frame on its socket forks a child that runs the work and
answers on the same socket; once the child has ended, the server sends ('exit', wait status). It ends
when its socket closes, or when its parent dies.
"""

from __future__ import annotations

import os
import socket
import sys

from ..engine.supervisor import die_with
from .child import receive, run_work, send

# What every call needs, imported before the first fork so that no child pays for it.
PRELOAD = ("numpy", "fmpy", "cosim.jobs.run", "cosim.jobs.compare", "cosim.api.work")


def serve(fd: int, parent: int) -> None:
    """The server's loop, until its socket closes."""
    die_with(parent)
    sock = socket.socket(fileno=fd)
    for name in PRELOAD:
        __import__(name)
    while True:
        message = receive(sock)
        if message is None or message[0] != "call":
            return
        _, target, kwargs, log, cwd, env = message
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                os.chdir(cwd)  # the caller's folder and environment now, not when the server started
                os.environ.clear()
                os.environ.update(env)
                with open(log, "w") as out:  # what the work prints, shown by the caller after the call
                    os.dup2(out.fileno(), 1)
                    os.dup2(out.fileno(), 2)
                send(sock, ("pid", os.getpid()))
                run_work(sock, target, kwargs)
            except BaseException:  # noqa: BLE001 - the server's loop must not run in this process
                code = 1
            finally:
                os._exit(code)
        try:
            os.setpgid(pid, pid)
        except OSError:
            pass
        _, status = os.waitpid(pid, 0)
        try:
            send(sock, ("exit", status))
        except OSError:
            return


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]))
