"""Run a command under this process as a subreaper, SIGKILL it after DELAY s, and report what of its tree is left.

    python tests/process_reaper.py DELAY WAIT COMMAND...

With PR_SET_CHILD_SUBREAPER, every descendant whose parent dies is re-parented to this process, so
the command's whole tree stays findable by walking /proc by parent after the command is gone. It
prints JSON: `before`, the tree just before the SIGKILL ([pid, command line]), and `left`, what of it
is still running WAIT s later (or sooner, once nothing is). It kills what is left before it exits.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import time

PR_SET_CHILD_SUBREAPER = 36


def tree(root: int) -> list[int]:
    """The pids of the running (not zombie) descendants of `root`."""
    children: dict[int, list[tuple[int, str]]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        children.setdefault(int(fields[1]), []).append((int(entry), fields[0]))
    found, todo = [], [root]
    while todo:
        for pid, state in children.get(todo.pop(), []):
            if state != "Z":
                found.append(pid)
            todo.append(pid)
    return found


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()[:200]
    except OSError:
        return "?"


def reap() -> None:
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def main() -> None:
    delay, wait, command = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3:]
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
    proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    me = os.getpid()
    before = [[pid, cmdline(pid)] for pid in tree(me)]
    proc.send_signal(signal.SIGKILL)
    end = time.monotonic() + wait
    left = tree(me)
    while left and time.monotonic() < end:
        time.sleep(0.1)
        reap()
        left = tree(me)
    print(json.dumps({"before": before, "left": [[pid, cmdline(pid)] for pid in left]}))
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    reap()


if __name__ == "__main__":
    main()
