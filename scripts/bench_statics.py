#!/usr/bin/env python3
"""What statics costs: the tension distributions of a plan, and planning under a tension cap.

On the paper's arc with masses (``problems/paper_arc_statics.toml``), in one
process, interleaved repeats of:

* ``qp`` planning the arc with no masses (the paper's arm as it was);
* the tension distributions that ``solve`` adds with masses: every node and
  every motion row (``StaticsModel.distribute``), timed alone;
* ``qp`` and ``nlp`` planning under the file's ``max_tension`` (the planners'
  own time, ``solve_time_s``).

Reports medians and the statics share of the planning time.  Writes
``results/bench_statics.json``.  Usage: ``python scripts/bench_statics.py [--repeats 7]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

from benchlib import machine, table, write_json

import eqplan
from eqplan.statics import statics_model

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    capped = eqplan.load_problem(ROOT / "problems" / "paper_arc_statics.toml")
    free = dataclasses.replace(capped, cables=dataclasses.replace(capped.cables, max_tension=None))
    bare = dataclasses.replace(capped, masses=None, cables=None)
    model = statics_model(free)
    blind = eqplan.solve(free, "qp")
    rows = blind.motion.active.reshape(len(blind.motion.t), -1)
    nodes = blind.active.reshape(len(blind.active), -1)

    def distributions():
        model.distribute(nodes)
        model.distribute(rows)

    runs = {
        "qp, no masses: planning": lambda: eqplan.solve(bare, "qp", motion=False).solve_time_s,
        "statics of its plan (nodes + motion rows)": lambda: _timed(distributions),
        "qp under max_tension: planning": lambda: eqplan.solve(capped, "qp", motion=False).solve_time_s,
        "nlp under max_tension: planning": lambda: eqplan.solve(capped, "nlp", motion=False).solve_time_s,
    }
    for fn in runs.values():  # warm-up: compile, build the NLP
        fn()
    samples: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeats):  # interleaved
        for name, fn in runs.items():
            samples[name].append(fn())
    med = {k: statistics.median(v) for k, v in samples.items()}
    base = med["qp, no masses: planning"]
    out = [[k, f"{1e3 * v:.2f}", f"{v / base:.2f}"] for k, v in med.items()]
    print(f"paper arc with masses: {len(nodes)} nodes, {len(rows)} motion rows; medians of {args.repeats}")
    print(table(["run", "time [ms]", "x qp planning"], out))
    capped_traj = eqplan.solve(capped, "qp")
    data = {
        "machine": machine(),
        "problem": str(capped.path),
        "nodes": len(nodes),
        "motion_rows": len(rows),
        "repeats": args.repeats,
        "median_s": med,
        "statics_share_of_qp_planning": med["statics of its plan (nodes + motion rows)"] / base,
        "blind_max_tension_N": blind.summary["max_tension_N"],
        "capped": {
            "max_tension_N": capped.cables.max_tension,
            "qp_status": capped_traj.status.value,
            "qp_max_tension_N": capped_traj.summary["max_tension_N"],
        },
    }
    path = write_json("bench_statics.json", data)
    print(f"wrote {path}")
    return 0


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    raise SystemExit(main())
