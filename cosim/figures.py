"""Paper-style PNG figures from a run, as the system file's [[figures]] describe them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .master import ConfigError, RunResult
from .results import atomic_file


def _panel_series(result: RunResult, panel: dict, where: str):
    """(label, values) pairs one panel draws."""
    scale = float(panel.get("scale", 1.0))
    kinds = [k for k in ("series", "error", "iae") if k in panel]
    if len(kinds) != 1:
        raise ConfigError(f"{where}: a panel needs exactly one of series, error, iae")
    kind = kinds[0]
    refs = panel[kind]
    missing = [r for r in refs if r not in result.names]
    if missing:
        return None, missing
    if kind == "series":
        labels = panel.get("labels", refs)
        return [(lab, scale * result.series(r)) for lab, r in zip(labels, refs)], []
    a, b = refs
    e = result.series(a) - result.series(b)
    if kind == "error":
        return [(panel.get("label", f"{a} - {b}"), scale * e)], []
    t = result.time
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (np.abs(e[1:]) + np.abs(e[:-1])) * np.diff(t))])
    return [(panel.get("label", f"int |{a} - {b}| dt"), scale * cum)], []


def write_figures(result: RunResult, figures: list[dict], out_dir: Path | str, title: str = "") -> list[Path]:
    """One PNG per figure whose variables were recorded; optional figures are skipped when they were not."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    written = []
    for i, fig_def in enumerate(figures):
        where = f"figures[{i}] ({fig_def.get('file', '?')})"
        panels = fig_def.get("panels", [])
        drawn = []
        for j, panel in enumerate(panels):
            series, missing = _panel_series(result, panel, f"{where} panel {j}")
            if missing:
                if fig_def.get("optional"):
                    drawn = None
                    break
                raise ConfigError(f"{where}: {', '.join(missing)} not recorded")
            drawn.append((panel, series))
        if not drawn or len(result.time) < 2:
            continue
        fig, axes = plt.subplots(len(drawn), 1, sharex=True, figsize=(7.5, 2.4 * len(drawn) + 0.6), squeeze=False)
        for ax, (panel, series) in zip(axes[:, 0], drawn):
            for label, y in series:
                ax.plot(result.time, y, label=label, lw=1.2)
            ax.set_ylabel(panel.get("ylabel", ""))
            ax.grid(True, alpha=0.3)
            if len(series) > 1:
                ax.legend(loc="best", fontsize=8)
        axes[-1, 0].set_xlabel("time [s]")
        heading = fig_def.get("title", "")
        if title:
            heading = f"{heading} - {title}" if heading else title
        if result.status != "ok":
            heading += f" ({result.status} at t = {result.end_time:.4g} s)"
        fig.suptitle(heading, fontsize=10)
        fig.tight_layout()
        path = out_dir / fig_def["file"]
        with atomic_file(path, "wb") as f:
            fig.savefig(f, format="png", dpi=110)
        plt.close(fig)
        written.append(path)
    return written
