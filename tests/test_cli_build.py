"""`hfv-cosim build`: the FMU where asked, rebuilt only when its inputs change."""

from __future__ import annotations

import hashlib
import subprocess
import sys

from cosim.cli import main
from plant_fmu.build import ensure_built


def test_build_command_writes_the_fmu_where_asked(tmp_path, capsys, plant_fmu):
    assert main(["build", "--out", str(tmp_path / "out")]) == 0
    fmu = tmp_path / "out" / "HfvPlant.fmu"
    digest = hashlib.sha256(fmu.read_bytes()).hexdigest()
    assert digest in capsys.readouterr().out
    assert digest == hashlib.sha256(plant_fmu.read_bytes()).hexdigest()


def test_commands_build_the_fmu_on_first_use_and_reuse_it(tmp_path):
    fmu = ensure_built(tmp_path)
    mtime = fmu.stat().st_mtime_ns
    assert ensure_built(tmp_path) == fmu and fmu.stat().st_mtime_ns == mtime
    (tmp_path / ".HfvPlant.digest").write_text("stale")
    ensure_built(tmp_path)
    assert fmu.stat().st_mtime_ns != mtime


def test_console_script_reports_errors_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "trim", "--fmu", str(tmp_path / "x.fmu")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "not found" in proc.stderr
    assert "Traceback" not in proc.stderr
