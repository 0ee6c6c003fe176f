"""`hfv-cosim gate`: run a scenario with a controller and pass only if the error bounds hold.

Writes a JUnit XML report (one test case for the run, one per bound: tracking errors, margins,
an FMU's step time) that CI systems display; the exit code is 0 only when every case passes. A run whose
process died (crashed, timed out, ran out of memory) is an `<error>` of the run's
case, and the bounds it never reached are `<skipped>` with the reason; a run that
ended early by itself (a Discard, an Error status) is a `<failure>` of the run's case and
its bounds are `<skipped>` (values within a bound after an FMU failed are no pass, and no
failure either); a run stopped by Ctrl-C, SIGTERM or SIGHUP is an `<error>` typed
`interrupted` or `terminated` in every case it left unjudged; an exceeded bound is a `<failure>`.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ..engine.supervisor import DIED
from ..reporting.durations import duration
from ..reporting.results import atomic_file
from ..reporting.statuses import ended


@dataclass
class Case:
    """One JUnit test case; `kind` says how a case that did not pass is reported: failure, error or skipped."""

    name: str
    passed: bool
    message: str
    seconds: float = 0.0
    kind: str = "failure"
    category: str = ""  # what happened to the run: its status (crashed, timeout, discard, ...); '' for a bound

    @property
    def label(self) -> str:
        return "PASS" if self.passed else {"failure": "FAIL", "error": "ERROR", "skipped": "SKIP"}[self.kind]


def cases(metrics: dict, bounds: dict[str, float]) -> list[Case]:
    """The run must end ok; for each tracked signal NAME, max |NAME~| <= bound."""
    status = metrics["status"]
    message = "ok" if status == "ok" else f"{status}: {metrics.get('reason', '')}"
    if status != "ok":
        stopped = status in STOPPED
        out = [Case("run completes", False, message, metrics.get("wall_time", 0.0),
                    kind="error" if status in DIED or stopped else "failure", category=status)]
        return out + [Case(f"max |{name}~| <= {bound:g}", False, not_judged(metrics), kind="error" if stopped
                           else "skipped", category=status if stopped else "") for name, bound in bounds.items()]
    out = [Case("run completes", True, message, metrics.get("wall_time", 0.0), category=status)]
    for name, bound in bounds.items():
        lo, hi = metrics.get(f"{name}_err_min", math.nan), metrics.get(f"{name}_err_max", math.nan)
        worst = max(abs(lo), abs(hi)) if math.isfinite(lo) and math.isfinite(hi) else math.nan
        ok = math.isfinite(worst) and worst <= bound and metrics["status"] == "ok"
        out.append(Case(f"max |{name}~| <= {bound:g}", ok,
                        f"max |{name}~| = {worst:.6g} ({name}~ in [{lo:.6g}, {hi:.6g}]), bound {bound:g}"))
    return out


STOPPED = ("interrupted", "terminated")  # a run stopped from outside: what it left unjudged is an error


def not_judged(metrics: dict) -> str:
    """Why a bound was not judged: how the run ended, in words ('the run ended in error at t = 0.2 s: ...')."""
    status, reason = metrics.get("status", ""), metrics.get("reason", "")
    end = metrics.get("rows_kept_to", metrics.get("end_time"))
    at = f" at t = {end:.6g} s" if isinstance(end, (int, float)) and math.isfinite(end) else ""
    timed = status in ("error", "discard", "interrupted", "terminated")  # it stopped at a communication point
    return f"not judged: the run {ended(status)}{at if timed else ''} ({reason})"


def step_cases(metrics: dict, bounds: dict[str, float], with_max: bool = False) -> list[Case]:
    """For each FMU NAME with a bound X [µs]: its doStep p99 (and with_max, its max) <= X.

    A run that ended early (a Discard, an Error, Ctrl-C) is judged on the steps it made. One whose process
    died is judged on the steps it completed before (metrics.json's partial step_timing) only where they
    exceed the bound: the step it died in was never timed, so steps within the bound are no pass, and that
    bound is skipped (the run's own case fails already)."""
    timing = metrics.get("step_timing") or {}
    status = metrics.get("status", "")
    out = []
    for name, bound in bounds.items():
        what = f"{name} doStep p99{' and max' if with_max else ''} <= {bound:g} µs"
        s = (timing.get(name) or {}).get("doStep")
        if not s or not s.get("count"):
            out.append(Case(what, False, f"not judged: no step of {name} was timed (the run {status}: "
                                         f"{metrics.get('reason', '')})", kind="skipped"))
            continue
        worst = max(s["p99_us"], s["max_us"]) if with_max else s["p99_us"]
        ok = math.isfinite(worst) and worst <= bound
        verdict = "within" if ok else "exceeds"
        timed = f"{name} doStep p50 {duration(s['p50_us'])}, p99 {duration(s['p99_us'])}, max " \
                f"{duration(s['max_us'])} at t = {s['max_at']:.6g} s over {s['count']} steps"
        if status in DIED:
            to = metrics.get("step_timing_to")
            timed += f" (to t = {to:.6g} s, where the run {ended(status)})" if isinstance(to, (int, float)) else ""
            if ok:
                out.append(Case(what, False, f"not judged: the run {ended(status)} in a step that was never timed; "
                                             f"{timed}: within the bound of {bound:g} µs", kind="skipped"))
                continue
        out.append(Case(what, ok, f"{timed}: {verdict} the bound of {bound:g} µs{'' if with_max else ' (p99)'}"))
    return out


def junit_xml(suite: str, all_cases: list[Case]) -> str:
    """A JUnit XML report of the cases: <failure>, <error> or <skipped> in each case that did not pass."""
    count = {k: sum(not c.passed and c.kind == k for c in all_cases) for k in ("failure", "error", "skipped")}
    total = sum(c.seconds for c in all_cases)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuites name="hfv-cosim" tests="{len(all_cases)}" failures="{count["failure"]}" '
             f'errors="{count["error"]}" skipped="{count["skipped"]}" time="{total:.3f}">',
             f'  <testsuite name={quoteattr(suite)} tests="{len(all_cases)}" failures="{count["failure"]}" '
             f'errors="{count["error"]}" skipped="{count["skipped"]}" time="{total:.3f}" '
             f'timestamp="{time.strftime("%Y-%m-%dT%H:%M:%S")}" hostname={quoteattr(platform.node())}>']
    for c in all_cases:
        head = f'    <testcase classname={quoteattr(suite)} name={quoteattr(c.name)} time="{c.seconds:.3f}"'
        if c.passed:
            lines.append(head + f'><system-out>{_escape(c.message)}</system-out></testcase>')
        elif c.kind == "skipped":
            lines += [head + ">", f'      <skipped message={quoteattr(c.message)}/>', "    </testcase>"]
        else:
            kind = c.category or ("error" if c.kind == "error" else "bound")
            lines += [head + ">", f'      <{c.kind} message={quoteattr(c.message)} type={quoteattr(kind)}>'
                      f'{_escape(c.message)}</{c.kind}>', "    </testcase>"]
    lines += ["  </testsuite>", "</testsuites>", ""]
    return "\n".join(lines)


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_junit(path: Path | str, suite: str, all_cases: list[Case]) -> Path:
    with atomic_file(path) as f:
        f.write(junit_xml(suite, all_cases))
    return Path(path)
