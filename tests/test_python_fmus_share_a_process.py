"""Several of our Python FMUs, one after another and side by side, in one process."""

from __future__ import annotations

import zipfile

from controller.build import build_lqr
from cosim.jobs.run import prepare


def test_controllers_run_one_after_another_in_one_process(build_dir):
    # Each run frees its FMUs and deletes their extraction directories; the next FMU must not
    # trip over the laws package an earlier one left in sys.modules.
    for controller in ("lqr", "sacd", "lqr", "sacd-improved", "sacd"):
        sc, master = prepare("nominal", controller=controller, build_dir=build_dir)
        result = master.run(0.5, sc.step)
        assert result.status == "ok", (controller, result.reason)


def test_building_after_python_fmus_ran_in_this_process(build_dir, plant_fmu, tmp_path):
    sc, master = prepare("nominal", controller="sacd", build_dir=build_dir)
    assert master.run(0.1, sc.step).status == "ok"
    fmu = build_lqr(tmp_path, plant_fmu)  # the builder must not use the FMU's bundled pythonfmu copy
    assert "binaries/linux64/LqrController.so" in zipfile.ZipFile(fmu).namelist()
    sc, master = prepare("nominal", controller=str(fmu), build_dir=build_dir)
    assert master.run(0.1, sc.step).status == "ok"
