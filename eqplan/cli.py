"""The ``eqplan`` command line.  Only this module prints.

Exit codes: 0 success; 1 the plan does not meet its tolerance or limits
(status ``unreachable``, ``failed`` or ``inaccurate``; the files are still
written, whole); 2 bad input (a problem file, an option), nothing written.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import typing
from pathlib import Path

import numpy as np

from . import __version__
from .planners import PLANNERS, planner_options, solve
from .planners.base import Status, Trajectory
from .problem import ProblemError, load_problem
from .results import default_out_dir, write_results

EXIT_OK, EXIT_PLAN, EXIT_INPUT = 0, 1, 2


class UsageError(Exception):
    """Bad command-line input (exit code 2)."""


def _parse_options(planner: str, pairs: list[str]) -> dict:
    """``KEY=VALUE`` strings -> typed options of ``planner``'s options dataclass."""
    spec = PLANNERS[planner]
    hints = typing.get_type_hints(spec.options)
    fields = {f.name for f in dataclasses.fields(spec.options)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise UsageError(f"option {pair!r}: expected KEY=VALUE")
        if key not in fields:
            raise UsageError(f"unknown option {key!r} for planner {planner!r}; valid: {', '.join(sorted(fields))}")
        hint = hints[key]
        try:
            if value.lower() == "none" and type(None) in typing.get_args(hint):
                out[key] = None
            elif hint is bool:
                out[key] = value.lower() in ("1", "true", "yes")
            elif hint is int:
                out[key] = int(value)
            elif hint is float or float in typing.get_args(hint):
                out[key] = float(value)
            else:
                out[key] = value
        except ValueError:
            raise UsageError(f"option {key}={value!r}: expected {hint}") from None
    return out


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def summary_table(trajs: list[Trajectory]) -> str:
    """A plain-text table of the main figures, one row per trajectory."""
    head = [
        "planner",
        "status",
        "max pos err [m]",
        "max dir err [deg]",
        "box excess [deg]",
        "time [s]",
        "iters",
    ]
    rows = [
        [
            t.planner,
            t.status.value,
            _fmt(t.summary["max_pos_err_m"]),
            _fmt(t.summary["max_dir_err_deg"]),
            _fmt(t.summary["max_limit_violation_deg"]),
            _fmt(t.solve_time_s),
            str(t.summary["iterations"]),
        ]
        for t in trajs
    ]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, rows)])


def cmd_info(args) -> int:
    problem = load_problem(args.problem)
    arm = problem.arm
    print(f"problem  {problem.path}")
    print(f"arm      {arm.describe()}")
    print(f"relaxed  alpha <= {np.degrees(arm.relaxed.alpha_max):.4g} deg (paper eq. 29)")
    tg = problem.targets
    reach = np.linalg.norm(tg.positions, axis=1).max()
    print(
        f"task     {problem.task['kind']}, {tg.nodes} nodes over {tg.times[-1]:g} s, "
        f"farthest target {reach:.4g} m from the base"
    )
    return EXIT_OK


def cmd_solve(args) -> int:
    problem = load_problem(args.problem)
    try:
        options = _parse_options(args.planner, args.option or [])
        planner_options(args.planner, **options)  # validate before any work
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    traj = solve(problem, args.planner, **options)
    out = Path(args.out) if args.out else default_out_dir(problem.name, args.planner)
    write_results(traj, out)
    print(f"{problem.name}: {problem.arm.describe()}")
    print(summary_table([traj]))
    if traj.plan.message:
        print(f"{traj.planner}: {traj.plan.message}")
    print(f"wrote {out / 'trajectory.csv'} and {out / 'summary.json'}")
    return EXIT_OK if traj.status is Status.OK else EXIT_PLAN


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="eqplan", description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="version", version=f"eqplan {__version__}")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log more (-v info, -vv debug)")
    sub = ap.add_subparsers(dest="command", required=True)
    problem_help = "problem file (TOML, see problems/); default: the paper's arc, packaged with eqplan"

    p = sub.add_parser("info", help="describe a problem: the arm, its limits, the task")
    p.add_argument("problem", nargs="?", help=problem_help)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("solve", help="plan a problem and write trajectory.csv and summary.json")
    p.add_argument("problem", nargs="?", help=problem_help)
    p.add_argument("--planner", choices=sorted(PLANNERS), default="qp", help="default: qp")
    p.add_argument("--out", help="output folder; default results/<problem>/<planner>/")
    p.add_argument(
        "-o",
        "--option",
        action="append",
        metavar="KEY=VALUE",
        help="planner option, repeatable (e.g. -o solver=osqp)",
    )
    p.set_defaults(func=cmd_solve)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (ProblemError, UsageError) as exc:
        print(f"eqplan: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("eqplan: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
