"""The worked example of docs/controllers.md is built, checked and gated here, so it cannot rot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from cosim.cli import main

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "pid_controller.py"


def test_the_example_builds_obeys_the_contract_and_passes_its_gate(cli_env, capsys):
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(EXAMPLE), "--dest", str(cli_env / "build")],
                   check=True, capture_output=True)
    fmu = cli_env / "build" / "PidController.fmu"
    assert main(["check-controller", str(fmu)]) == 0
    assert main(["gate", "--controller", str(fmu), "--max-V-err", "0.35", "--max-h-err", "3",
                 "--junit", str(cli_env / "gate.xml")]) == 0
    out = capsys.readouterr().out
    assert "gate PidController on nominal: passed" in out


def test_the_commands_in_the_docs_are_the_ones_tested():
    docs = (EXAMPLE.parent.parent / "docs" / "controllers.md").read_text()
    assert "python -m pythonfmu build -f examples/pid_controller.py --dest build/" in docs
    assert "hfv-cosim gate --controller build/PidController.fmu --max-V-err 0.35 --max-h-err 3" in docs
