"""docs/master.md's API section: every example runs as it stands, each in a fresh interpreter."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from .conftest import ROOT


def api_examples() -> list[tuple[str, str]]:
    """(heading, code) of every ```python block in docs/master.md's section "The Python API"."""
    text = (ROOT / "docs" / "master.md").read_text()
    section = text.split("\n## The Python API\n", 1)[1].split("\n## ", 1)[0]
    out, heading = [], "intro"
    for part in re.split(r"(?m)^### ", section):
        heading = part.splitlines()[0].split(":")[0].strip() if part.strip() else heading
        out += [(heading, code) for code in re.findall(r"```python\n(.*?)```", part, re.S)]
    return out


EXAMPLES = api_examples()


def test_the_api_section_has_an_example_for_every_function():
    import cosim

    shown = "\n".join(code for _, code in EXAMPLES)
    functions = [n for n in cosim.__all__ if n[0].islower() and n not in ("shutdown",) and not n.startswith("__")]
    missing = [n for n in functions if f"cosim.{n}(" not in shown]
    assert not missing, f"no example calls {missing}"


@pytest.mark.parametrize("heading, code", EXAMPLES, ids=[f"{h}-{i}" for i, (h, _) in enumerate(EXAMPLES)])
def test_each_example_of_the_api_section_runs_as_a_user_pastes_it(heading, code, build_dir, tmp_path):
    script = tmp_path / "example.py"
    script.write_text(code)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "HFV_COSIM_BUILD_DIR": str(build_dir)})
    assert proc.returncode == 0, f"{heading}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-4000:]
