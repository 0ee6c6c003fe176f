"""An importer nobody here wrote: libcosim (through libcosimpy) runs the plant alone."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu

from plant_fmu.variables import STATES

libcosimpy = pytest.importorskip("libcosimpy")
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

STEP_NS = 1_000_000  # 1 ms
START = {"Q_init": 0.002, "delta_e": 0.22}


def test_libcosim_runs_the_plant_and_matches_fmpy(plant_fmu, vr):
    execution = CosimExecution.from_step_size(STEP_NS)
    slave = CosimLocalSlave(fmu_path=str(plant_fmu), instance_name="plant")
    index = execution.add_local_slave(slave)
    assert index >= 0
    for name, value in START.items():
        assert execution.real_initial_value(index, vr[name], value)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    refs = [vr[s] for s in STATES]
    rows = []
    for _ in range(2000):
        assert execution.step(1)
        rows.append(observer.last_real_values(index, refs))
    ours = simulate_fmu(str(plant_fmu), stop_time=2.0, output_interval=1e-3, start_values=START)
    theirs = np.array(rows)
    mine = np.array([ours[s][1:] for s in STATES]).T
    assert theirs.shape == mine.shape
    np.testing.assert_allclose(theirs, mine, rtol=1e-12, atol=1e-12)
