"""The tool as another repository's CI installs it: a wheel in a fresh venv, run from an empty directory.

This is the CI recipe of docs/controllers.md, step by step; `.ci/run` runs it with the suite.
"""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from fmpy import read_model_description

from plant_fmu import __version__

from .conftest import ROOT, assert_no_fatal_output


def sh(cmd: list[str], cwd: Path, env: dict, expected: int = 0, timeout: float = 900) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == expected, f"{' '.join(map(str, cmd))}: exit {proc.returncode}\n{proc.stderr[-3000:]}"
    assert_no_fatal_output(proc.stdout + proc.stderr)
    return proc.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A venv that cannot see the checkout, with the wheel built from it installed: (bin dir, env)."""
    d = tmp_path_factory.mktemp("wheel")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HFV_COSIM_BUILD_DIR", "VIRTUAL_ENV")}
    sh([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(d / "dist"),
        str(ROOT)], d, env)
    wheel = next((d / "dist").glob("hfv_cosim-*.whl"))
    sh([sys.executable, "-m", "venv", str(d / "venv")], d, env)
    bin_dir = d / "venv" / "bin"
    sh([str(bin_dir / "pip"), "install", "-q", str(wheel)], d, env)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env['PATH']}"
    return bin_dir, env


def test_the_ci_recipe_runs_from_a_wheel_in_a_fresh_venv(installed, tmp_path):
    bin_dir, env = installed
    work = tmp_path / "ci"
    work.mkdir()
    hfv = str(bin_dir / "hfv-cosim")
    # 1. The installed tool sees no checkout: the scenarios come from the package.
    assert "nominal" in sh([hfv, "scenarios"], work, env) and str(ROOT) not in sh([hfv, "scenarios"], work, env)
    assert sh([str(bin_dir / "python"), "-m", "cosim", "--version"], work, env).strip() == f"hfv-cosim {__version__}"
    # 2. The main job, from an empty directory: FMUs land in ./build/fmus, results in ./results.
    sh([hfv, "run", "--stop-time", "2"], work, env)
    assert (work / "results" / "nominal" / "metrics.json").exists()
    assert {p.name for p in (work / "build" / "fmus").glob("*.fmu")} >= {"HfvPlant.fmu", "SacdController.fmu"}
    site = next((bin_dir.parent / "lib").glob("python*/site-packages"))
    assert not list(site.rglob("*.fmu"))  # never built into site-packages
    # 3. A controller of one's own: the PID example, built with pythonfmu, checked and gated.
    sh([hfv, "init", "mine"], work, env)
    sh([str(bin_dir / "python"), "-m", "pythonfmu", "build", "-f", "mine/pid_controller.py", "--dest", "build/"],
       work, env)
    sh([hfv, "check-controller", "build/PidController.fmu"], work, env)
    sh([hfv, "gate", "--controller", "build/PidController.fmu", "--max-V-err", "0.35", "--max-h-err", "3",
        "--junit", "gate.xml"], work, env)
    # 4. The JUnit file parses; a failing gate exits 1 with its failure in the report.
    suite = ET.parse(work / "gate.xml").getroot().find("testsuite")
    assert suite.get("tests") == "3" and suite.get("failures") == "0"
    sh([hfv, "gate", "--controller", "build/PidController.fmu", "--max-h-err", "0.001", "--stop-time", "20",
        "--junit", "strict.xml"], work, env, expected=1)
    assert ET.parse(work / "strict.xml").getroot().find("testsuite").get("failures") == "1"
    sh([hfv, "gate", "--controller", "build/PidController.fmu", "--max-err", "nothing=1"], work, env, expected=2)
    # 5. Every other command works from here too.
    sh([hfv, "compare", "--controllers", "lqr,build/PidController.fmu", "--stop-time", "1", "--out", "cmp"], work, env)
    sh([hfv, "campaign", "--controller", "lqr", "--samples", "1", "--workers", "1", "--stop-time", "1",
        "--out", "camp"], work, env)
    sh([hfv, "export-ssp", "--out", "nominal.ssp"], work, env)
    sh([hfv, "build", "--out", "other"], work, env)
    assert "Level-flight trim" in sh([hfv, "trim"], work, env)
    assert {p.name for p in work.iterdir()} >= {"cmp", "camp", "nominal.ssp", "other"}


def test_every_fmu_the_tool_builds_names_the_package_version(build_dir):
    for fmu in sorted(build_dir.glob("*.fmu")):
        tool = read_model_description(str(fmu)).generationTool
        assert tool.startswith(f"hfv-cosim {__version__}"), (fmu.name, tool)


def test_the_docs_give_the_recipe_that_is_tested():
    docs = (ROOT / "docs" / "controllers.md").read_text()
    for line in ("pip wheel --no-deps .", "hfv-cosim init mine",
                 "python -m pythonfmu build -f mine/pid_controller.py --dest build/",
                 "hfv-cosim check-controller build/PidController.fmu",
                 "hfv-cosim gate --controller build/PidController.fmu --max-V-err 0.35 --max-h-err 3 --junit gate.xml"):
        assert line in docs, line
