"""`hfv-cosim compare`: several controllers on the same plant, scenario and master, side by side.

Each controller runs in its own process (`hfv-cosim run`, which supervises its FMUs in
a child of its own), so a crash, a hang or a module clash in one cannot touch the
others; each leaves its own result.csv and metrics.json, which say where a run died. The comparison reads those back and writes comparison.csv,
comparison.md (a Table-I-style table, with the scenario's published results beside)
and overlay figures.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy.util import read_csv

from ..config import catalog
from ..config.catalog import CONTROLLER_INSTANCE
from ..config.scenario import load_scenario
from ..engine.interrupt import INTERRUPT, Interrupt
from ..engine.master import ConfigError
from ..engine.supervisor import DEFAULT_MAX_MEMORY_MB
from ..reporting.results import atomic_file, probe_outputs
from .isolation import run_child

COLUMNS = ("controller", "status", "reason", "{t}_err_min", "{t}_err_max", "iae_{t}", "rms_{t}",
           "{c}_rms_dev", "{c}_variation", "{c}_saturated_time", "us_per_step", "real_time_factor")
# The controller FMU's doStep wall time (metrics.json's step_timing): what its frame costs, beside what it achieves.
STEP_COLUMNS = {f"controller_doStep_{k}_us": f"{k}_us" for k in ("p50", "p99", "max")}


@dataclass
class Entry:
    """One controller's run: its label, where it ran, and its metrics (or why there are none)."""

    label: str
    controller: str
    out_dir: Path
    metrics: dict
    returncode: int

    @property
    def status(self) -> str:
        return self.metrics.get("status", "crashed")


def _label(controller: str, taken: set[str]) -> str:
    base = Path(controller).stem if controller.endswith(".fmu") else controller
    label, k = base, 2
    while label in taken:
        label, k = f"{base}-{k}", k + 1
    taken.add(label)
    return label


BACKSTOP_SECONDS = 60.0  # a run's own supervisor stops it at its time limit; this long after, compare does


def _run_one(label: str, controller: str, scenario: str, out_dir: Path, extra: list[str], timeout: float | None,
             build_dir: str, interrupt: Interrupt) -> Entry:
    if interrupt.requested:
        return Entry(label, controller, out_dir, {"status": "interrupted", "reason": "not started (Ctrl-C)"}, 1)
    for stale in (out_dir / "metrics.json", out_dir / "result.csv", out_dir / "result.csv.part"):
        stale.unlink(missing_ok=True)  # a child that dies early must not leave the last compare's files tabled
    cmd = [sys.executable, "-m", "cosim.cli", "run", "--scenario", scenario, "--controller", controller,
           "--out", str(out_dir), "--build-dir", build_dir, *extra]
    child = run_child(cmd, timeout=timeout + BACKSTOP_SECONDS if timeout else None,
                      env=dict(os.environ, HFV_COSIM_BUILD_DIR=build_dir), interrupt=interrupt)
    metrics_file = out_dir / "metrics.json"
    if child.returncode in (0, 1) and metrics_file.exists():  # 1: the run ended early, with its results
        return Entry(label, controller, out_dir, json.loads(metrics_file.read_text()), child.returncode)
    status, reason = child.failure()
    return Entry(label, controller, out_dir, {"status": status, "reason": reason},
                 -1 if child.returncode is None else child.returncode)


def compare(scenario: str, controllers: list[str], out_dir: Path | str, step: float | None = None,
            scheme: str | None = None, stop_time: float | None = None, jobs: int = 1,
            timeout: float | None = None, build_dir: Path | str = catalog.DEFAULT_BUILD_DIR,
            progress=None, interrupt: Interrupt = INTERRUPT, max_memory_mb: float = DEFAULT_MAX_MEMORY_MB
            ) -> list[Entry]:
    """Run every controller on the scenario in its own process and write the comparison into out_dir.

    Ctrl-C stops the running children at their next communication point, starts no more,
    and tables what there is (the unfinished rows as interrupted).
    """
    sc = load_scenario(scenario)  # fail early, in this process, on a bad scenario
    if not controllers:
        raise ConfigError("compare needs at least one controller")
    for c in controllers:
        if not (c in catalog.CONTROLLERS or (c.endswith(".fmu") and Path(c).is_file())):
            raise ConfigError(f"no controller '{c}' (known: {', '.join(catalog.CONTROLLERS)}, "
                              "or the path of an existing .fmu)")
    out_dir = Path(out_dir)
    probe_outputs([out_dir / "comparison.csv", out_dir / "comparison.md"])
    extra = []
    for flag, value in (("--step", step), ("--scheme", scheme), ("--stop-time", stop_time), ("--timeout", timeout),
                        ("--max-memory", max_memory_mb)):
        if value is not None:
            extra += [flag, str(value)]
    taken: set[str] = set()
    plan = [(_label(c, taken), c) for c in controllers]
    build_dir = str(build_dir)
    # Build the shared FMUs once, here, rather than racing in every run.
    for _, c in plan:
        if not c.endswith(".fmu") and c in catalog.CONTROLLERS:
            interrupt.check("while building the FMUs")
            catalog.controller(c, build_dir)
    interrupt.check("while building the FMUs")
    catalog.reference(build_dir)

    entries: list[Entry] = []
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(_run_one, label, c, str(sc.path), out_dir / "runs" / label, extra, timeout, build_dir,
                               interrupt) for label, c in plan]
        for i, fut in enumerate(futures):
            entries.append(fut.result())
            if progress:
                progress(i + 1, len(futures))
    write_comparison(sc, entries, out_dir)
    return entries


def comparison_row(entry: Entry, trackings, commands) -> dict:
    """One controller's row of comparison.csv: its status, reason and metrics."""
    m = entry.metrics
    row = {"controller": entry.label, "status": entry.status, "reason": m.get("reason", "")}
    for key in COLUMNS[3:]:
        names = [t.name for t in trackings] if "{t}" in key else [c.name for c in commands] if "{c}" in key else [None]
        for n in names:
            k = key.format(t=n, c=n)
            row[k] = m.get(k, math.nan)
    step = ((m.get("step_timing") or {}).get(CONTROLLER_INSTANCE) or {}).get("doStep") or {}
    for column, key in STEP_COLUMNS.items():
        value = step.get(key)  # None: metrics.json's null, a run that timed no step
        row[column] = float(value) if isinstance(value, (int, float)) else math.nan
    return row


def _fmt(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def write_comparison(sc, entries: list[Entry], out_dir: Path) -> list[Path]:
    """comparison.csv, comparison.md and the overlay figures of the runs that left results."""
    trackings, commands = sc.system.tracking, sc.system.commands
    rows = [comparison_row(e, trackings, commands) for e in entries]
    keys = list(rows[0]) if rows else []
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    with atomic_file(out_dir / "comparison.csv") as f:
        f.write(buf.getvalue())
    ran = next((e.metrics for e in entries if "stop_time" in e.metrics and "step" in e.metrics), {})
    step, stop, scheme = ran.get("step", sc.step), ran.get("stop_time", sc.stop_time), ran.get("scheme", sc.scheme)
    lines = [f"# {sc.name}: controllers side by side", "",
             f"{sc.description}. As run: step {step:g} s, to t = {stop:g} s, scheme {scheme}, same plant and "
             "master for every controller; each ran in its own process.", ""]
    head = ["controller", "status"] + [f"{t.name}~ [{t.unit}]" for t in trackings] + \
           [f"int abs({t.name}~)" for t in trackings] + [f"RMS {t.name}~" for t in trackings] + \
           [f"{c.name} RMS dev." for c in commands] + [f"{c.name} sat. [s]" for c in commands] + ["µs/step"] + \
           ["controller step p50 / p99 / max [µs]"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, bounds in sc.published.items():
        cells = [label, "published"] + [f"{bounds[t.name][0]:g} .. {bounds[t.name][1]:g}" if t.name in bounds else ""
                                        for t in trackings]
        lines.append("| " + " | ".join(cells + [""] * (len(head) - len(cells))) + " |")
    for e, r in zip(entries, rows):
        status = r["status"] if r["status"] == "ok" else f"{r['status']}: {r['reason']}".replace("|", "/")[:120]
        cells = [e.label, status]
        cells += [f"{_fmt(r[f'{t.name}_err_min'])} .. {_fmt(r[f'{t.name}_err_max'])}" for t in trackings]
        cells += [_fmt(r[f"iae_{t.name}"]) for t in trackings] + [_fmt(r[f"rms_{t.name}"]) for t in trackings]
        cells += [_fmt(r[f"{c.name}_rms_dev"]) for c in commands] + [_fmt(r[f"{c.name}_saturated_time"]) for c in commands]
        cells += [_fmt(r["us_per_step"])]
        steps = [r[c] for c in STEP_COLUMNS]
        cells += [" / ".join(map(_fmt, steps)) if math.isfinite(steps[0]) else ""]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "µs/step: the whole macro step (every FMU and the master); controller step: the wall time of the "
              "controller FMU's doStep alone, over every step (metrics.json's step_timing; percentiles from a "
              "histogram, at most 6 % high). Each run had the machine to itself only if --jobs was 1.", "",
              "Figures: " + ", ".join(f"`{p.name}`" for p in _overlays(sc, entries, out_dir)), ""]
    with atomic_file(out_dir / "comparison.md") as f:
        f.write("\n".join(lines))
    return [out_dir / "comparison.csv", out_dir / "comparison.md"]


def _overlays(sc, entries: list[Entry], out_dir: Path) -> list[Path]:
    import matplotlib  # heavy: imported on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    data = {}
    for e in entries:
        f = e.out_dir / "result.csv"
        if f.exists():
            try:
                data[e.label] = read_csv(str(f))
            except Exception:
                continue  # a run that left no readable series is in the table, not in the figures
    written = []
    panels = [(f"error_{t.name}.png", f"{t.name} - {t.name}_ref [{t.unit}]", t.signal, t.reference, False)
              for t in sc.system.tracking]
    panels += [(f"iae_{t.name}.png", f"int abs({t.name} - {t.name}_ref) dt", t.signal, t.reference, True)
               for t in sc.system.tracking]
    panels += [(f"command_{c.name}.png", f"{c.name} [{c.display_unit or c.unit}]", c.applied, None, False)
               for c in sc.system.commands]
    scale = {c.applied: c.display_scale for c in sc.system.commands}
    for name, ylabel, a, b, cumulative in panels:
        fig, ax = plt.subplots(figsize=(7.5, 3.4))
        for label, d in data.items():
            if a not in d.dtype.names or (b and b not in d.dtype.names):
                continue
            y = d[a] - d[b] if b else d[a] * scale.get(a, 1.0)
            if cumulative:
                y = np.concatenate([[0.0], np.cumsum(0.5 * (np.abs(y[1:]) + np.abs(y[:-1])) * np.diff(d["time"]))])
            ax.plot(d["time"], y, lw=1.1, label=label)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{sc.name}: {ylabel}", fontsize=10)
        fig.tight_layout()
        with atomic_file(out_dir / name, "wb") as f:
            fig.savefig(f, format="png", dpi=110)
        plt.close(fig)
        written.append(out_dir / name)
    return written
