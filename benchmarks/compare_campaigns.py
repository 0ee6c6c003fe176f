"""Two campaigns with the same draws, side by side: success by factor, paired errors, a scatter figure.

    python benchmarks/compare_campaigns.py results/campaign-nominal-sacd results/campaign-nominal-nbc --out docs/figures/robustness
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def load(d: Path) -> dict[int, dict]:
    return {r["index"]: r for r in map(json.loads, (d / "runs.jsonl").read_text().splitlines())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    A, B = load(args.a), load(args.b)
    common = sorted(set(A) & set(B))
    assert all(A[i]["parameters"] == B[i]["parameters"] for i in common), "not the same draws"
    na, nb = json.loads((args.a / "campaign.json").read_text())["controller"], \
        json.loads((args.b / "campaign.json").read_text())["controller"]

    def maxabs(r, name):
        lo, hi = r.get(f"{name}_err_min"), r.get(f"{name}_err_max")
        return max(abs(lo), abs(hi)) if r.get("status") == "ok" and lo is not None else np.nan

    factors = {
        "all runs": lambda r: True,
        "gauss-seidel": lambda r: r["scheme"] == "gauss-seidel",
        "jacobi": lambda r: r["scheme"] == "jacobi",
        "sensor noise on": lambda r: r["parameters"].get("plant.sigma_h_meas", 0) > 0,
        "sensor noise off": lambda r: r["parameters"].get("plant.sigma_h_meas", 0) == 0,
        "elevator lag > 10 ms": lambda r: r["parameters"].get("plant.tau_delta_e", 0) > 0.01,
        "elevator lag <= 10 ms": lambda r: r["parameters"].get("plant.tau_delta_e", 0) <= 0.01,
        "CM_0 above nominal": lambda r: r["parameters"].get("plant.CM_0", 0) > 0.18979,
        "CM_0 below nominal": lambda r: r["parameters"].get("plant.CM_0", 0) <= 0.18979,
    }
    print(f"| subset | runs | {na} success | {nb} success | {na} median max abs(h~) | {nb} median max abs(h~) |")
    print("|---|---|---|---|---|---|")
    for label, pick in factors.items():
        idx = [i for i in common if pick(A[i])]
        sa = sum(A[i].get("success", False) for i in idx)
        sb = sum(B[i].get("success", False) for i in idx)
        ha = np.nanmedian([maxabs(A[i], "h") for i in idx]) if idx else np.nan
        hb = np.nanmedian([maxabs(B[i], "h") for i in idx]) if idx else np.nan
        print(f"| {label} | {len(idx)} | {sa} ({100 * sa / max(1, len(idx)):.0f} %) | "
              f"{sb} ({100 * sb / max(1, len(idx)):.0f} %) | {ha:.3g} | {hb:.3g} |")
    both = sum(A[i].get("success") and B[i].get("success") for i in common)
    only_a = sum(bool(A[i].get("success")) and not B[i].get("success") for i in common)
    only_b = sum(bool(B[i].get("success")) and not A[i].get("success") for i in common)
    print(f"\npaired: both succeed {both}, only {na} {only_a}, only {nb} {only_b}, of {len(common)}")
    ha = np.array([maxabs(A[i], "h") for i in common])
    hb = np.array([maxabs(B[i], "h") for i in common])
    ok = np.isfinite(ha) & np.isfinite(hb)
    print(f"max abs(h~): {na} smaller in {int(np.sum(ha[ok] < hb[ok]))} of {int(ok.sum())} paired completed runs; "
          f"median ratio {nb}/{na} {np.median(hb[ok] / ha[ok]):.2f}")
    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        args.out.mkdir(parents=True, exist_ok=True)
        fig, ax = plt.subplots(figsize=(5, 4.6))
        ax.loglog(ha[ok], hb[ok], "o", ms=4, alpha=0.7)
        lim = [min(ha[ok].min(), hb[ok].min()) * 0.8, max(ha[ok].max(), hb[ok].max()) * 1.2]
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.axvline(2.0, color="tab:red", lw=0.8, ls=":")
        ax.axhline(2.0, color="tab:red", lw=0.8, ls=":")
        ax.set_xlabel(f"{na}: max abs(h~) [ft]")
        ax.set_ylabel(f"{nb}: max abs(h~) [ft]")
        ax.set_title("same draws, run by run (dotted: Table I's 2 ft)", fontsize=9)
        fig.tight_layout()
        fig.savefig(args.out / "paired_h.png", dpi=110)
        plt.close(fig)


if __name__ == "__main__":
    main()
