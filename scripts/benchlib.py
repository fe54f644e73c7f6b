"""Shared helpers of the benchmark scripts: timing, machine description, output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent.parent / "results"


def machine() -> dict:
    """What the numbers were measured on."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import casadi
    import numpy
    import qpsolvers

    import eqplan

    here = Path(__file__).resolve().parent.parent / "eqplan"
    if Path(eqplan.__file__).resolve().parent != here:  # a benchmark measures this tree, not another copy
        raise SystemExit(f"eqplan is imported from {eqplan.__file__}, not this tree; run pip install -e .")
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "casadi": casadi.__version__,
        "numpy": numpy.__version__,
        "qpsolvers": qpsolvers.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "eqplan": str(Path(eqplan.__file__).parent),
    }


def median_time(fn, repeats: int = 7, number: int = 1, warmup: int = 1) -> float:
    """Median over ``repeats`` of the mean wall time of ``number`` calls of ``fn`` [s]."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def table(head: list[str], rows: list[list]) -> str:
    cells = [[str(c) for c in r] for r in [head, *rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(head))]

    def fmt(r):
        pairs = enumerate(zip(r, widths, strict=True))
        return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in pairs)

    return "\n".join([fmt(cells[0]), fmt(["-" * w for w in widths]), *map(fmt, cells[1:])])


def write_json(name: str, data: dict) -> Path:
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / name
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path


def obstacle(table: dict):
    """One ``[[scene.obstacles]]`` table as an :class:`eqplan.scene.Obstacle`, through the problem file's own parser."""
    from eqplan.problem import obstacle_from_table

    return obstacle_from_table(table)


def solved(traj) -> bool:
    """A plan in a scene that keeps every promise: within 1e-12 m and 1e-10 deg on the chain, inside the box,
    status ``ok``, and the clearance at least the margin at every node and every motion row."""
    import eqplan

    s = traj.summary
    ok = s["max_pos_err_m"] <= 1e-12 and s["max_dir_err_deg"] <= 1e-10 and s["max_limit_violation_deg"] == 0
    return bool(ok and traj.plan.status is eqplan.Status.OK and s["min_clearance_m"] >= traj.problem.scene.margin)
