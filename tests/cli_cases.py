"""Bad-input cases of the command line, each run in a folder of its own (tests of refusals before anything runs)."""

from __future__ import annotations

import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable


def run_each_in_a_folder(cwd: Path, env: dict, cases: list, args_of: Callable[[Callable, Path], list[str]]) -> list:
    """Each case (name, setup, expected) as `python -m cosim.cli ARGS`, ARGS = args_of(setup, folder), in a folder
    of its own holding a copy of cwd/scenarios, two at a time: (name, args, expected, proc, seconds, folder) each."""

    def one(case):
        name, setup, expected = case
        d = cwd / name
        (d / "scenarios").mkdir(parents=True)
        for f in (cwd / "scenarios").iterdir():
            (d / "scenarios" / f.name).write_text(f.read_text())
        args = args_of(setup, d)
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=d, env=env, capture_output=True,
                              text=True, timeout=120)
        return name, args, expected, proc, time.monotonic() - t0, d

    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(one, cases))
