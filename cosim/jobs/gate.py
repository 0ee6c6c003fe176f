"""`hfv-cosim gate`: run a scenario with a controller and pass only if the error bounds hold.

Writes a JUnit XML report (one test case for the run, one per bound) that CI
systems display; the exit code is 0 only when every case passes.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ..reporting.results import atomic_file


@dataclass
class Case:
    name: str
    passed: bool
    message: str
    seconds: float = 0.0


def cases(metrics: dict, bounds: dict[str, float]) -> list[Case]:
    """The run must end ok; for each tracked signal NAME, max |NAME~| <= bound."""
    out = [Case("run completes", metrics["status"] == "ok",
                "ok" if metrics["status"] == "ok" else f"{metrics['status']}: {metrics.get('reason', '')}",
                metrics.get("wall_time", 0.0))]
    for name, bound in bounds.items():
        lo, hi = metrics.get(f"{name}_err_min", math.nan), metrics.get(f"{name}_err_max", math.nan)
        worst = max(abs(lo), abs(hi)) if math.isfinite(lo) and math.isfinite(hi) else math.nan
        ok = math.isfinite(worst) and worst <= bound and metrics["status"] == "ok"
        out.append(Case(f"max |{name}~| <= {bound:g}", ok,
                        f"max |{name}~| = {worst:.6g} ({name}~ in [{lo:.6g}, {hi:.6g}]), bound {bound:g}"))
    return out


def junit_xml(suite: str, all_cases: list[Case]) -> str:
    """A JUnit XML report of the cases."""
    failures = sum(not c.passed for c in all_cases)
    total = sum(c.seconds for c in all_cases)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuites name="hfv-cosim" tests="{len(all_cases)}" failures="{failures}" time="{total:.3f}">',
             f'  <testsuite name={quoteattr(suite)} tests="{len(all_cases)}" failures="{failures}" errors="0" '
             f'skipped="0" time="{total:.3f}" timestamp="{time.strftime("%Y-%m-%dT%H:%M:%S")}" '
             f'hostname={quoteattr(platform.node())}>']
    for c in all_cases:
        head = f'    <testcase classname={quoteattr(suite)} name={quoteattr(c.name)} time="{c.seconds:.3f}"'
        if c.passed:
            lines.append(head + f'><system-out>{_escape(c.message)}</system-out></testcase>')
        else:
            lines += [head + ">", f'      <failure message={quoteattr(c.message)}>{_escape(c.message)}</failure>',
                      "    </testcase>"]
    lines += ["  </testsuite>", "</testsuites>", ""]
    return "\n".join(lines)


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_junit(path: Path | str, suite: str, all_cases: list[Case]) -> Path:
    with atomic_file(path) as f:
        f.write(junit_xml(suite, all_cases))
    return Path(path)
