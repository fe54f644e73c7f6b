#!/usr/bin/env python3
"""The four example openings solved by ``qp``: ``results/<kind>/qp/`` and one figure, ``results/openings.png``.

Each panel: the obstacles, the arm at the node (blue), its body along the approach (thin grey, every
tenth motion row of the approach phase) and the target direction.
Usage: ``python scripts/threading_figure.py``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import eqplan  # noqa: E402
from eqplan.plots import _chain_points, _equal_axes_3d, draw_obstacles, png_bytes  # noqa: E402
from eqplan.results import write_results  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("window", "box_opening", "pipes", "shelf")


def main() -> int:
    fig = plt.figure(figsize=(12, 11), constrained_layout=True)
    for i, kind in enumerate(KINDS):
        problem = eqplan.load_problem(ROOT / "problems" / f"{kind}.toml")
        traj = eqplan.solve(problem, "qp")
        write_results(traj, ROOT / "results" / kind / "qp")
        ax = fig.add_subplot(2, 2, i + 1, projection="3d")
        pts = draw_obstacles(ax, problem.scene)
        m = traj.motion
        rows = np.flatnonzero(m.phase == "approach")[::10]
        every = []
        for r in rows:
            body = _chain_points(problem.arm, m.active[r])
            every.append(body)
            ax.plot(*body.T, "-", color="0.6", lw=0.6)
        node = _chain_points(problem.arm, traj.active[0])
        every.append(node)
        ax.plot(*node.T, "-", color="tab:blue", lw=2.5, label="node")
        p, a = problem.targets.positions[0], problem.targets.directions[0]
        ax.quiver(*p, *(0.3 * a), color="tab:red", lw=1.5)
        _equal_axes_3d(ax, np.vstack(every + ([np.array(pts)] if pts else [])))
        s = traj.summary
        ax.set_title(
            f"{kind}: {s['status']}, {s.get('approach', {}).get('method')}, "
            f"least clearance {s['min_clearance_m'] * 100:.2f} cm"
        )
        ax.view_init(elev=18, azim=-60 + 40 * i)
    out = ROOT / "results" / "openings.png"
    out.write_bytes(png_bytes(fig))
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
