"""The margins job's figures: per channel, how the error envelope grows against the gain and the delay."""

from __future__ import annotations

import math
from pathlib import Path


def growth(trial: dict) -> float:
    """The largest late-to-early envelope ratio of a trial (inf when it did not complete)."""
    env = trial.get("envelopes") or {}
    if trial.get("status") != "ok" or not env:
        return math.inf
    ratios = [late / early if early else math.inf for early, late in env.values()
              if early is not None and late is not None]
    return max(ratios) if ratios else math.inf


def write_margin_figures(summary: dict, out_dir: Path | str) -> list[Path]:
    """margins_<channel>.png: envelope growth against k (dB) and against the delay (ms), margins marked."""
    import matplotlib  # heavy: imported on use

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: imported on use

    out = []
    growth_limit = summary["criterion"]["growth"]
    for ch, margins in summary["margins"].items():
        fig, (ax_k, ax_d) = plt.subplots(1, 2, figsize=(11, 4.2))
        for ax, kinds, unit in ((ax_k, ("gain_up", "gain_down"), "dB"), (ax_d, ("delay",), "ms")):
            for kind in kinds:
                trials = sorted(summary["trials"][f"{ch}.{kind}"], key=lambda t: t["value"])
                xs = [t["value"] for t in trials]
                ys = [growth(t) for t in trials]
                finite_top = max([y for y in ys if math.isfinite(y)] + [growth_limit]) * 1.3
                ax.plot(xs, [y if math.isfinite(y) else finite_top for y in ys], "o-", color="0.4", lw=0.8)
                for t, y in zip(trials, ys):
                    ax.plot(t["value"], y if math.isfinite(y) else finite_top, "o",
                            color="tab:green" if t["stable"] else "tab:red")
                m = margins[kind]
                if m["margin"] is None:  # a trial died: no margin to mark
                    continue
                ax.axvline(m["margin"], color="tab:blue", ls="--", lw=1)
                ax.annotate(m["text"], (m["margin"], growth_limit), textcoords="offset points", xytext=(4, 8),
                            color="tab:blue", fontsize=8)
            ax.axhline(growth_limit, color="tab:red", ls=":", lw=1)
            ax.set_yscale("log")  # decay (< 1) and blow-up (>> 1) on one axis
            ax.set_xlabel(f"{'gain k' if unit == 'dB' else 'transport delay'} [{unit}]")
            ax.set_ylabel("envelope growth, late / early window")
            ax.grid(alpha=0.3)
        ax_k.set_title(f"{ch}: gain (red: unstable; top: did not complete)", fontsize=9)
        ax_d.set_title(f"{ch}: delay", fontsize=9)
        fig.suptitle(f"Margins of {summary['controller']} on {summary['scenario']}, {ch} loop", fontsize=10)
        fig.tight_layout()
        path = Path(out_dir) / f"margins_{ch}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out
