"""A local Dask worker ends when the command that started it is gone (a Dask preload: `dask_setup`).

A command killed outright (SIGKILL, the OOM killer) runs no clean-up, and its local cluster's
worker processes would be re-parented and live on. Each worker watches its parent instead and
ends within `POLL_SECONDS` of it; the processes the worker started (supervised runs) die with it
(they ask the kernel for that: cosim/engine/supervisor.py). A thread that polls rather than the
kernel's parent-death signal, which follows the parent's thread that started the process, and Dask
starts workers from threads it does not keep.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

from ..engine.supervisor import FOLDER_PREFIX

POLL_SECONDS = 0.5


def dask_setup(worker=None) -> None:
    """Dask's preload hook: start watching this process's parent."""
    watch_parent(os.getppid())


def watch_parent(parent: int) -> threading.Thread:
    """End this process (exit 1) as soon as its parent is no longer `parent`."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_SECONDS)
        # The folders of the runs this worker supervises (their processes die with it): nobody else removes them.
        for folder in Path(tempfile.gettempdir()).glob(f"{FOLDER_PREFIX}{os.getpid()}-*"):
            shutil.rmtree(folder, ignore_errors=True)
        os._exit(1)

    thread = threading.Thread(target=watch, name="hfv-cosim-parent-watch", daemon=True)
    thread.start()
    return thread
