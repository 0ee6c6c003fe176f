"""Masters written by others run the exported SSP: libcosim matches our Jacobi run; FMPy's simulate_ssp runs it."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from cosim.jobs.run import prepare
from cosim.jobs.ssp import export_ssp

SECONDS = 20.0
COMPARED = ["plant.V", "plant.h", "plant.gamma", "plant.theta", "plant.Q", "plant.Phi", "plant.delta_e",
            "reference.V_ref", "reference.h_ref", "controller.Phi", "controller.delta_e"]


@pytest.fixture(scope="module")
def exported(build_dir, tmp_path_factory):
    sc, master = prepare("nominal", controller="lqr", build_dir=build_dir)
    ssp = export_ssp(master, tmp_path_factory.mktemp("ssp") / "nominal.ssp", sc.name, 0.0, SECONDS, sc.step)
    ours = master.run(SECONDS, sc.step, "jacobi", record_every=1)
    assert ours.status == "ok"
    return sc, master, ssp, ours


def test_ssp_package_holds_the_system_and_its_fmus(exported):
    _, master, ssp, _ = exported
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        ssd = z.read("SystemStructure.ssd").decode()
    assert {"SystemStructure.ssd", "resources/HfvPlant.fmu", "resources/HfvReferenceNative.fmu",
            "resources/LqrController.fmu"} <= names
    assert ssd.count("<ssd:Connection ") == len(master.connections)
    assert 'name="V_step1_value"><ssv:Real value="7800.0"/>' in ssd


def test_fmpy_reads_the_ssd_with_schema_validation(exported):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(exported[2]))  # validates against the SSP 1.0 schema
    assert sorted(c.name for c in ssd.system.elements) == ["controller", "plant", "reference"]


def test_libcosim_runs_the_exported_ssp_and_matches_our_jacobi_run(exported):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    sc, master, ssp, ours = exported
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(sc.step * 1e9)))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = {(s.name.decode() if isinstance(s.name, bytes) else s.name): s.index for s in execution.slave_infos()}
    refs = []
    for name in COMPARED:
        comp, var = name.split(".")
        refs.append((index[comp], master.fmus[comp].vars[var].valueReference))
    rows = []
    for _ in range(int(round(SECONDS / sc.step))):
        assert execution.step(1)
        rows.append([observer.last_real_values(i, [vr])[0] for i, vr in refs])
    theirs = np.array(rows)
    mine = np.column_stack([ours.series(n)[1:] for n in COMPARED])
    scale = np.maximum(np.abs(mine).max(axis=0), 1e-12)
    worst = (np.abs(theirs - mine) / scale).max(axis=0)
    # Measured: 3.1e-10 on Q (whose scale is 1e-4 rad/s), 4e-11 on the others; libcosim and our Jacobi make the
    # same calls in the same order, libcosim counts time in integer nanoseconds.
    assert worst.max() < 1e-9, dict(zip(COMPARED, worst))


def test_fmpy_simulate_ssp_runs_it_but_starts_from_zero_inputs(exported):
    from fmpy.ssp.simulation import simulate_ssp

    from cosim.jobs.ssp import fmpy_parameter_set

    sc, master, ssp, ours = exported
    res = simulate_ssp(str(ssp), stop_time=2.0, step_size=sc.step, parameter_set=fmpy_parameter_set(master)[0])
    assert len(res) in (2000, 2001)  # it advances time by repeated addition, so it may take one step more
    # simulate_ssp sets every input connector to 0.0 before the first step (no initial exchange), so the
    # controller's first sample is V = h = 0 and the plant's first step flies Phi = delta_e = 0. Our run
    # and libcosim pass the initialized outputs first. The trajectories therefore differ from the start:
    mine_phi = ours.series("controller.Phi")[1]
    assert abs(res["controller.Phi"][0] - mine_phi) > 1e-3
    assert res["plant.V_meas"][0] < ours.series("plant.V")[1] - 1e-4  # the first step flew without thrust
