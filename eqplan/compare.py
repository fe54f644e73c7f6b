"""Run several planners on one problem and tabulate them side by side.

The numbers come from each planner's own :attr:`Trajectory.summary` (errors
measured on the 2Nn-axis chain), so the comparison and the per-planner
``summary.json`` files always agree.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from .planners import solve
from .planners.base import Trajectory
from .problem import Problem

DEFAULT_PLANNERS = ("rr", "qp", "nlp")
#: With a scene, the comparison also shows ``qp`` blind to it (where the scene-blind plan runs).
SCENE_PLANNERS = ("rr", "qp-blind", "qp", "nlp")
#: Runs that are a planner with options: name -> (planner, options).
VARIANTS = {"qp-blind": ("qp", {"scene": False}), "nlp-blind": ("nlp", {"scene": False})}


def default_planners(problem: Problem) -> tuple[str, ...]:
    """The runs of ``eqplan compare``: with a scene, ``qp`` blind to it as well."""
    from .scene import checks_anything

    return SCENE_PLANNERS if checks_anything(problem.scene, problem.arm) else DEFAULT_PLANNERS


#: Columns of the comparison: (key in the summary, header, kind); kind
#: ``time`` marks columns that vary from run to run.
COLUMNS = [
    ("planner", "planner", "text"),
    ("status", "status", "text"),
    ("max_pos_err_m", "worst pos. err [m]", "error"),
    ("median_pos_err_m", "median pos. err [m]", "error"),
    ("max_dir_err_deg", "worst dir. err [deg]", "error"),
    ("median_dir_err_deg", "median dir. err [deg]", "error"),
    ("max_limit_violation_deg", "box excess [deg]", "violation"),
    ("max_relaxed_violation_deg", "eq. 29 excess [deg]", "violation"),
    ("joint_path_length_rad", "joint path [rad]", "value"),
    ("max_joint_step_deg", "largest step [deg]", "value"),
    ("min_clearance_m", "min clearance [m]", "value"),
    ("max_tension_N", "max tension [N]", "value"),
    ("iterations", "iterations", "int"),
    ("solve_time_s", "time [s]", "time"),
]


def run_all(
    problem: Problem,
    planners: Sequence[str] = DEFAULT_PLANNERS,
    on_done: Callable[[str, Trajectory], None] | None = None,
    options: dict[str, dict[str, Any]] | None = None,
) -> list[Trajectory]:
    """Solve ``problem`` with each planner or :data:`VARIANTS` name (``options[name]`` passed on);
    ``on_done`` after each."""
    out = []
    for name in planners:
        planner, extra = VARIANTS.get(name, (name, {}))
        traj = solve(problem, planner, **extra, **(options or {}).get(name, {}))
        traj.label = name if name != planner else ""
        out.append(traj)
        if on_done is not None:
            on_done(name, traj)
    return out


def comparison_rows(trajs: Sequence[Trajectory]) -> list[dict[str, Any]]:
    """One dict per planner with the :data:`COLUMNS` keys (plus the tolerance used)."""
    rows = []
    for t in trajs:
        s = t.summary
        row = {key: s.get(key) for key, _, _ in COLUMNS}
        row["planner"] = t.name
        row["tolerance_pos_m"], row["tolerance_dir_deg"] = t.tolerance
        row["message"] = s["message"]
        for name, v in s.get("constraint_violations", {}).items():  # the planner's other constraints
            if name not in SHOWN_CONSTRAINTS:
                row[f"{name} excess [{v['unit']}]"] = v["max"]
        rows.append(row)
    return rows


#: Constraints whose violations :data:`COLUMNS` already shows (the box and eq. 29, the box around the
#: relaxed set being inside eq. 29's; the clearance by the least clearance, the tension limit by the
#: largest tension); each other constraint of a plan (the rate limit) gets its own column.
SHOWN_CONSTRAINTS = ("box", "relaxed box", "relaxed", "clearance", "tension")


#: Limit excesses below this [deg] are round-off of the conversions (1e-9 deg = 2e-11 rad).
VIOLATION_ROUNDOFF_DEG = 1e-9


def format_cell(value, kind: str, tolerance: float | None = None) -> str:
    """Text of one table cell.

    Errors far below their tolerance are round-off, whose last digits differ
    between machines: they are shown as a bound, ``< 1e-13``, and otherwise
    with three significant digits; so are limit excesses of round-off size.
    """
    if kind == "text":
        return str(value)
    if value is None:
        return "-"
    if kind == "int":
        return str(int(value))
    if kind == "time":
        return f"{value:.3g}"
    v = float(value)
    if v == 0:
        return "0"
    if kind == "error" and tolerance is not None and v < tolerance / 10:
        return f"< 1e{math.ceil(math.log10(v))}"
    if kind == "violation" and v < VIOLATION_ROUNDOFF_DEG:
        return f"< {VIOLATION_ROUNDOFF_DEG:g}"
    return f"{v:.3g}"


def shown_columns(rows: Sequence[dict[str, Any]]) -> list[tuple[str, str, str]]:
    """The :data:`COLUMNS` that some row has (``min_clearance_m`` only with a scene, ``max_tension_N``
    only with masses)."""
    shown = [c for c in COLUMNS if any(r.get(c[0]) is not None for r in rows)]
    extra = dict.fromkeys(k for r in rows for k in r if k.endswith("]") and " excess [" in k)
    at = next((i + 1 for i, c in enumerate(shown) if c[0] == "max_relaxed_violation_deg"), len(shown))
    return shown[:at] + [(k, k, "violation") for k in extra] + shown[at:]


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The comparison as a Markdown table."""
    columns = shown_columns(rows)
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    rule = "|" + "|".join("---" if kind == "text" else "---:" for _, _, kind in columns) + "|"
    lines = [head, rule]
    for r in rows:
        cells = []
        for key, _, kind in columns:
            tol = r["tolerance_dir_deg"] if "dir" in key else r["tolerance_pos_m"]
            cells.append(format_cell(r.get(key), kind, tol))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
