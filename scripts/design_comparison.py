#!/usr/bin/env python3
"""Workspace maps of arm designs side by side: volumes and the y = 0 slice of each.

Reads ``results/design/<name>/`` as written by
``eqplan workspace problems/<name>.toml --step 0.25 --directions 6 --out results/design/<name>``
for each name given (default: the paper's arm and two variants), prints a
table and writes ``results/design/comparison.png`` and ``comparison.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ["paper_arc", "design_20deg", "design_4x8"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=DEFAULT)
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = ROOT / "results" / "design"
    fig, axes = plt.subplots(1, len(args.names), figsize=(4.6 * len(args.names), 4.6), constrained_layout=True)
    rows = []
    for ax, name in zip(np.atleast_1d(axes), args.names, strict=True):
        summary = json.loads((base / name / "summary.json").read_text())
        data = np.load(base / name / "workspace.npz")
        k = len(summary["directions"])
        frac = data["reached"].reshape(-1, k).mean(axis=1)
        pts = data["points"][::k]
        on = np.abs(pts[:, 1]) < summary["step_m"] / 2
        sc = ax.scatter(pts[on, 0], pts[on, 2], c=frac[on], cmap="viridis", vmin=0, vmax=1, marker="s", s=22)
        ax.set_aspect("equal")
        parts = summary["arm"].split(", ")  # N x n joints, links, axes, DOF, box, length
        ax.set_title(f"{name}: {', '.join(parts[:2])}\n{', '.join(parts[4:])}", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        fc = summary.get("forward_check", {})
        rows.append(
            {
                "name": name,
                "arm": summary["arm"],
                "reachable_volume_m3": summary["reachable_volume_m3"],
                "dexterous_volume_m3": summary["dexterous_volume_m3"],
                "problems": summary["problems"],
                "forward_check": f"{fc.get('cells_reached')} / {fc.get('cells_hit')}",
            }
        )
    fig.colorbar(sc, ax=axes, shrink=0.8, label="fraction of the 6 directions reached (slice y = 0)")
    fig.savefig(base / "comparison.png", dpi=100)
    (base / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
    for r in rows:
        print(
            f"{r['name']:14s} reachable {r['reachable_volume_m3']:7.2f} m^3  dexterous {r['dexterous_volume_m3']:7.2f}"
            f" m^3  forward check {r['forward_check']}  ({r['arm']})"
        )
    print(f"wrote {base / 'comparison.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
