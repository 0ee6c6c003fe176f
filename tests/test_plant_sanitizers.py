"""The plant's C sources under AddressSanitizer and UndefinedBehaviorSanitizer."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from plant_fmu.build import CFLAGS, shipped_sources

DRIVER = Path(__file__).parent / "c" / "plant_driver.c"
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"]


@pytest.fixture(scope="module")
def driver(tmp_path_factory, plant_fmu) -> Path:
    """The driver linked with the sources shipped in the built FMU."""
    work = tmp_path_factory.mktemp("asan")
    sources = shipped_sources(plant_fmu, work / "sources")
    exe = work / "plant_driver"
    flags = [f for f in CFLAGS if f not in ("-fPIC", "-fvisibility=hidden")]
    cmd = ["gcc", *flags, *SANITIZE, "-I", str(work / "sources"), "-o", str(exe), str(DRIVER),
           *map(str, sources), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


def test_cs_and_me_sequences_run_clean_under_asan_and_ubsan(driver):
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:halt_on_error=1",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    proc = subprocess.run([str(driver)], capture_output=True, text=True, env=env, timeout=300)
    report = proc.stderr
    assert "AddressSanitizer" not in report and "runtime error" not in report, report[-4000:]
    assert "LeakSanitizer" not in report, report[-4000:]
    assert proc.returncode == 0, proc.stdout[-2000:] + report[-2000:]
    assert "0 failures" in proc.stdout
    assert "left its envelope" in proc.stdout  # the discard was logged through the callback
