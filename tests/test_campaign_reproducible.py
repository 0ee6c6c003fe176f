"""A small campaign gives, bit for bit, the table committed beside this test.

The documented campaigns (docs/robustness.md) are committed tables; a change that moves the
trajectories in their last digits must not pass unnoticed. This test runs the first runs of the
documented SACD and NBC campaigns (default uncertainty, seed 1: sensor noise, elevator lag, both
schemes), shortened to 10 s, and compares every column but the wall time as text.

When a change moves them on purpose, say why in its commit and regenerate the tables:

    HFV_COSIM_REGENERATE=1 python -m pytest tests/test_campaign_reproducible.py -n 0

The tables are this machine kind's: the plant's libm calls and numpy's exp pick their code by the
processor's features, which may differ in the last bit (docs/robustness.md, "Reproducing a table").
So the table's file names what it was made with; where that differs from here, the comparison is
to 1e-8 relative with the same statuses, and says so.
"""

from __future__ import annotations

import csv
import json
import os
import platform
from pathlib import Path

import numpy as np
import pytest

from cosim.jobs.campaign import run_campaign

from .conftest import ROOT

DATA = Path(__file__).parent / "data"
SAMPLES, STOP_TIME = 4, 10.0
NOT_COMPARED = ("wall_time", "host", "pid")


def table(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in NOT_COMPARED} for row in csv.DictReader(path.open())]


def made_with() -> dict:
    """What decides the last bits besides our code: the processor's features libm and numpy choose by,
    glibc's and numpy's versions."""
    flags = set()
    if Path("/proc/cpuinfo").exists():
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    return {"machine": platform.machine(), "cpu_flags": sorted(flags & {"fma", "avx2", "avx512f", "sse4_2"}),
            "libc": list(platform.libc_ver()), "numpy": np.__version__,
            "python": platform.python_version()}  # sum() compensates its rounding from Python 3.12 on


def close(a: str, b: str) -> bool:
    try:
        x, y = float(a), float(b)
    except ValueError:
        return a == b
    return x == y or abs(x - y) <= 1e-8 * max(abs(x), abs(y))


@pytest.mark.parametrize("controller", ["sacd", "nbc"])
def test_the_documented_campaigns_first_runs_equal_the_committed_table_bit_for_bit(controller, build_dir,
                                                                                    shared_cluster, tmp_path):
    out = tmp_path / "campaign"
    run_campaign("nominal", controller, SAMPLES, str(ROOT / "scenarios" / "uncertainty-default.toml"), out, seed=1,
                 scheduler=shared_cluster.address, stop_time=STOP_TIME, build_dir=str(build_dir))
    committed = DATA / f"campaign-{controller}-seed1-{SAMPLES}x{STOP_TIME:g}s.csv"
    stamp = committed.with_suffix(".json")
    if os.environ.get("HFV_COSIM_REGENERATE"):
        committed.write_text((out / "runs.csv").read_text())
        stamp.write_text(json.dumps(made_with(), indent=1) + "\n")
    now, then = table(out / "runs.csv"), table(committed)
    assert [r["index"] for r in now] == [r["index"] for r in then]
    exact = json.loads(stamp.read_text()) == made_with()
    same = (lambda a, b: a == b) if exact else close
    moved = [f"run {a['index']} {k}: {b.get(k)} -> {a[k]}" for a, b in zip(now, then) for k in a
             if not same(a[k], b.get(k, ""))]
    assert not moved, (f"the campaign moved ({'bit for bit' if exact else 'beyond 1e-8: made on another '}"
                       f"{'' if exact else 'kind of processor, ' + stamp.name}; say why, then regenerate: see this "
                       "file's docstring):\n" + "\n".join(moved[:20]))
    assert [r["status"] for r in now] == [r["status"] for r in then]
