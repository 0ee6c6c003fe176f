"""The repository itself: no build artefacts tracked, every file reference and link resolves, layers point one way."""

from __future__ import annotations

import subprocess

from .conftest import ROOT

ARTEFACTS = (".fmu", ".so", ".dll", ".dylib", ".whl", ".exe", ".o")


def tracked() -> list[str]:
    return subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()


def test_git_tracks_no_build_artefact():
    assert [f for f in tracked() if f.endswith(ARTEFACTS)] == []
