"""The ``eqplan`` command line.  Only this module prints.

Exit codes: 0 success; 1 the plan does not meet its tolerance or limits
(status ``unreachable``, ``failed`` or ``inaccurate``; the files are still
written, whole); 2 bad input (a problem file, an option, an unusable path),
nothing written; 130 interrupted (Ctrl-C), 143 terminated (SIGTERM), nothing
new written; 141 the reader of the standard output closed it (``| head``), as
a shell reports a program that SIGPIPE ended: silently, the files written
until then whole.  No input gives a traceback: one only shows a bug in eqplan.

The signal handlers are installed before the heavy imports (CasADi, numpy),
which happen inside the guarded part of :func:`main`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from . import __version__
from .errors import EqplanError
from .interrupt import Terminated, install_handlers, settle
from .planner_registry import REGISTERED

EXIT_OK, EXIT_PLAN, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143
EXIT_PIPE = 141
#: The planners' names, for the parser, from the registry (which imports no planner).
PLANNER_NAMES = tuple(sorted(REGISTERED))


#: Caps of ``eqplan workspace`` checked before anything is allocated: tip directions, targets (grid
#: points x directions), random restarts per target, and bytes of random configurations held at once
#: (``--seeds``, ``--check``).
MAX_DIRECTIONS = 10_000
MAX_TARGETS = 50_000_000
MAX_RESTARTS = 1_000
MAX_SAMPLE_BYTES = 2 * 10**9


class UsageError(EqplanError):
    """Bad command-line input (exit code 2)."""


def _parse_options(planner: str, pairs: list[str]) -> dict:
    """``KEY=VALUE`` strings -> typed options of ``planner``'s options dataclass.

    Booleans are ``true`` or ``false``; whole numbers and numbers as Python
    writes them; ``none`` where the option may be unset.  Ranges are checked
    by the options dataclass itself.
    """
    from .planners import PLANNERS
    from .planners.options import field_kinds

    kinds = field_kinds(PLANNERS[planner].options)
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise UsageError(f"option {pair!r}: expected KEY=VALUE")
        if key not in kinds:
            raise UsageError(f"unknown option {key!r} for planner {planner!r}; valid: {', '.join(sorted(kinds))}")
        kind, allows_none = kinds[key]
        text = value.strip().lower()
        if allows_none and text == "none":
            out[key] = None
        elif kind is bool:
            if text not in ("true", "false"):
                raise UsageError(f"option {key}={value!r}: expected true or false")
            out[key] = text == "true"
        elif kind is int:
            try:
                out[key] = int(value)
            except ValueError:
                raise UsageError(f"option {key}={value!r}: expected a whole number") from None
        elif kind is float:
            try:
                out[key] = float(value)
            except ValueError:
                raise UsageError(f"option {key}={value!r}: expected a number") from None
        else:
            out[key] = value
    return out


def check_writable(path: Path, what: str = "output folder", folder: bool = True) -> None:
    """Raise :class:`UsageError` unless ``path`` can be written, creating nothing.

    A folder (``folder=True``) must be an existing folder or creatable under
    its nearest existing parent; a file must not be a folder, and its folder
    must be writable or creatable.
    """
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise UsageError(f"{path}: the {what} is a file, expected a folder")
        if not folder and path.is_dir():
            raise UsageError(f"{path}: the {what} is a folder, expected a file name")
    parent = path if folder and path.is_dir() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{path}: cannot create the {what}: {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{path}: cannot write the {what}: {parent} is not writable")


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def summary_table(trajs) -> str:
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
    rows = []
    summaries = [t.summary for t in trajs]  # computed on each access: once per row
    tensions = any("max_tension_N" in s for s in summaries)
    if tensions:
        head.insert(5, "max tension [N]")
    for t, s in zip(trajs, summaries, strict=True):
        row = [
            t.name,
            t.status.value,
            _fmt(s["max_pos_err_m"]),
            _fmt(s["max_dir_err_deg"]),
            _fmt(s["max_limit_violation_deg"]),
            _fmt(t.solve_time_s),
            str(s["iterations"]),
        ]
        if tensions:
            row.insert(5, _fmt(s["max_tension_N"]) if "max_tension_N" in s else "-")
        rows.append(row)
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, rows)])


def cmd_info(args) -> int:
    import numpy as np

    from .problem import load_problem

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


def cmd_cache(args) -> int:
    from .kinematics import disk_cache

    root = disk_cache.folder()
    if root is None:
        print(f"the disk cache of compiled models is off ({disk_cache.ENV}={os.environ[disk_cache.ENV]})")
        return EXIT_OK
    if args.clear:
        removed = disk_cache.clear()
        print(f"removed {removed} compiled models from {root}")
        return EXIT_OK
    entries = disk_cache.entries()
    print(f"{len(entries)} compiled models, {disk_cache.size() / 1e6:.1f} MB, in {root}")
    print(f"remove them with 'eqplan cache --clear'; {disk_cache.ENV}=off switches the cache off")
    return EXIT_OK


def cmd_solve(args) -> int:
    from .planners import planner_options, solve
    from .planners.base import Status
    from .problem import load_problem
    from .results import default_out_dir, write_results

    problem = load_problem(args.problem)
    options = _parse_options(args.planner, args.option or [])
    planner_options(args.planner, **options)  # validate before any work
    out = Path(args.out) if args.out else default_out_dir(problem.name, args.planner)
    check_writable(out)
    traj = solve(problem, args.planner, **options)
    write_results(traj, out)
    print(f"{problem.name}: {problem.arm.describe()}")
    print(summary_table([traj]))
    if traj.plan.message:
        print(f"{traj.planner}: {traj.plan.message}")
    m = traj.motion
    print(
        f"motion: {m.info['timing']} timing, {m.duration:.3f} s ({m.info['approach_duration_s']:.3f} s approach), "
        f"{len(m.t)} samples every {m.settings.control_period:g} s"
        + (f"; too fast for the limits: slowed by {m.slowdown:.4g}" if m.status == "too_fast" else "")
    )
    s = traj.summary
    if "max_tension_N" in s:
        low, high = s["tension_bounds_N"]
        bounds = f"[{low:g}, {high:g}] N" if high is not None else f">= {low:g} N"
        where = s["tension_infeasible_at"]
        print(
            f"statics: cable tensions {s['min_tension_N']:.4g} to {s['max_tension_N']:.4g} N over every node and "
            f"motion row, bounds {bounds}" + (f"; cannot be held at {where}" if where else "")
        )
    print(f"wrote {out / 'trajectory.csv'}, {out / 'motion.csv'} and {out / 'summary.json'}")
    return EXIT_OK if traj.status is Status.OK else EXIT_PLAN


class Progress:
    """A one-line progress bar on stderr, shown only when stderr is a terminal."""

    def __init__(self, total: int, label: str, stream=None):
        self.total, self.label, self.done = total, label, 0
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._draw("")

    def _draw(self, note: str) -> None:
        if self.enabled:
            width = 24
            fill = int(width * self.done / max(1, self.total))
            bar = "#" * fill + "." * (width - fill)
            self.stream.write(f"\r{self.label} [{bar}] {self.done}/{self.total} {note:<24}")
            self.stream.flush()

    def step(self, note: str = "") -> None:
        self.done += 1
        self._draw(note)
        if self.enabled and self.done >= self.total:
            self.stream.write("\n")
            self.stream.flush()


def cmd_compare(args) -> int:
    from .compare import VARIANTS, comparison_rows, default_planners, markdown_table, run_all
    from .planners import PLANNERS
    from .planners.base import Status
    from .problem import load_problem
    from .results import result_files, to_json, write_atomically

    problem = load_problem(args.problem)
    planners = args.planners.split(",") if args.planners else list(default_planners(problem))
    for name in planners:
        if name not in PLANNERS and name not in VARIANTS:
            raise UsageError(f"unknown planner {name!r}; choose from {', '.join([*PLANNERS, *VARIANTS])}")
    out = Path(args.out) if args.out else Path("results") / problem.name
    check_writable(out)
    steps = len(planners) + (0 if args.no_plots else 4)
    bar = Progress(steps, f"compare {problem.name}")
    trajs = run_all(problem, planners, on_done=lambda name, t: bar.step(f"{name}: {t.status.value}"))
    rows = comparison_rows(trajs)
    table_md = markdown_table(rows)
    files: dict[Path, str | bytes] = {}
    for t in trajs:
        files.update(result_files(t, out / t.name))
    files[out / "comparison.json"] = to_json(
        {"problem": str(problem.path), "arm": problem.arm.describe(), "planners": rows}
    )
    files[out / "comparison.md"] = f"# {problem.name}: {problem.arm.describe()}\n\n" + table_md
    if not args.no_plots:
        from . import plots

        files[out / "errors.png"] = plots.png_bytes(plots.errors_figure(trajs))
        bar.step("errors.png")
        shown = next((t for t in trajs if t.name == "qp"), trajs[-1])
        files[out / "configurations.png"] = plots.png_bytes(plots.configurations_figure(shown))
        bar.step("configurations.png")
        files[out / "joints.png"] = plots.png_bytes(plots.joints_figure(trajs))
        bar.step("joints.png")
        files[out / "motion.png"] = plots.png_bytes(plots.motion_figure(shown))
        bar.step("motion.png")
    write_atomically(files)
    print(f"{problem.name}: {problem.arm.describe()}")
    print(summary_table(trajs))
    for t in trajs:
        if t.plan.message:
            print(f"{t.name}: {t.plan.message}")
    print(f"wrote {len(files)} files under {out}/")
    # a run blind to the scene is there to show the collision it makes: it does not fail the comparison
    judged = [t for t in trajs if not t.label.endswith("-blind")]
    return EXIT_OK if all(t.status is Status.OK for t in judged) else EXIT_PLAN


def cmd_export_urdf(args) -> int:
    from .problem import load_problem
    from .urdf import arm_urdf

    problem = load_problem(args.problem)
    if args.output not in (None, "-"):
        check_writable(Path(args.output), "URDF file", folder=False)
    text = arm_urdf(problem.arm, name=problem.name)
    if args.output in (None, "-"):
        sys.stdout.write(text)
    else:
        from .results import write_atomically

        write_atomically({Path(args.output): text})
        print(f"wrote {args.output}: {problem.arm.describe()}")
    return EXIT_OK


#: Frames per second of an animation of a motion (its samples are taken at this rate).
ANIMATION_FPS = 10.0
#: Most frames of an animation (an hour at 10 frames per second).
MAX_FRAMES = 36_000


def cmd_animate(args) -> int:
    import numpy as np

    from . import plots
    from .result_folder import read_result_folder
    from .results import write_file_atomically

    folder = Path(args.folder)
    if args.fps is not None and not (args.fps > 0 and args.fps < 1e4):
        raise UsageError(f"--fps {args.fps}: expected a number of frames per second in (0, 10000)")
    result = read_result_folder(folder)
    problem, active = result.problem, result.active
    times = phases = None
    if result.motion is not None:  # the motion, approach included, at real time
        m = result.motion
        fps = args.fps or ANIMATION_FPS
        frames = m.t[-1] * fps + 1
        if frames > MAX_FRAMES:
            raise UsageError(
                f"--fps {fps:g}: {frames:.3g} frames for a {m.t[-1]:.4g} s motion; expected at most {MAX_FRAMES}"
            )
        pick = np.unique(np.searchsorted(m.t, np.arange(0.0, m.t[-1] + 1e-9, 1.0 / fps)).clip(0, len(m.t) - 1))
        active, times, phases = m.active[pick], m.t[pick], m.phase[pick]
    out = Path(args.output) if args.output else folder / "animation.gif"
    check_writable(out, "GIF file", folder=False)
    bar = Progress(len(active), f"animate {result.summary.get('planner', '')}")
    with write_file_atomically(out) as tmp:
        plots.animation_gif(
            problem,
            active,
            tmp,
            fps=args.fps or (ANIMATION_FPS if times is not None else None),
            on_frame=lambda i, n: bar.step(),
            times=times,
            phases=phases,
        )
    print(f"wrote {out}: {len(active)} frames")
    return EXIT_OK


def cmd_view(args) -> int:
    from .result_folder import read_result_folder
    from .results import write_file_atomically
    from .view import view_page

    folder = Path(args.folder)
    out = Path(args.output) if args.output else folder / "view.html"
    check_writable(out, "HTML file", folder=False)
    result = read_result_folder(folder)
    html = view_page(result)
    with write_file_atomically(out) as tmp:
        Path(tmp).write_text(html, encoding="utf-8")
    print(f"wrote {out}: {len(html) / 1e6:.2f} MB, open it in a browser (no network needed)")
    return EXIT_OK


def cmd_export_ros(args) -> int:
    from .result_folder import read_result_folder
    from .results import write_file_atomically
    from .ros import write_mcap

    folder = Path(args.folder)
    out = Path(args.output)
    check_writable(out, "MCAP file", folder=False)
    result = read_result_folder(folder, need_motion=True)
    with write_file_atomically(out) as tmp:
        counts = write_mcap(result, tmp, cables=args.cables)
    topics = ", ".join(f"{topic} ({n} points)" for topic, n in counts.items())
    print(f"wrote {out}: {topics}")
    return EXIT_OK


def _bar(total: int, label: str):
    """A tqdm progress bar on stderr (shown on a terminal only)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="chunk", disable=None, leave=False, file=sys.stderr)


def _workers(args) -> int:
    from .parallel import default_workers

    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise UsageError(f"--workers {workers}: expected a whole number >= 1")
    return workers


def cmd_workspace(args) -> int:
    import time

    import numpy as np

    from . import workspace as ws
    from .kinematics.directions import unit_vector
    from .parallel import run_chunks
    from .problem import load_problem
    from .results import write_atomically

    problem = load_problem(args.problem)
    if not (args.step > 0 and np.isfinite(args.step)):
        raise UsageError(f"--step {args.step}: expected a grid spacing in m > 0")
    cells = (2 * problem.arm.length / args.step) ** 3
    if cells > 5e7:
        raise UsageError(
            f"--step {args.step}: {cells:.3g} grid cells for a {problem.arm.length:g} m arm; expected "
            "a coarser grid (at most 5e7 cells)"
        )
    if args.direction is not None:
        try:
            d = np.array([float(v) for v in args.direction.split(",")])
        except ValueError:
            d = np.zeros(0)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.abs(d).max() > 0:
            raise UsageError(f"--direction {args.direction!r}: expected three numbers x,y,z, not all zero")
        directions = unit_vector(d)[None]
    else:
        if not 1 <= args.directions <= MAX_DIRECTIONS:
            raise UsageError(f"--directions {args.directions}: expected a whole number >= 1 and <= {MAX_DIRECTIONS:,}")
        directions = ws.fibonacci_directions(args.directions)
    targets = ws.grid_count(problem.arm.length, args.step) * len(directions)
    if targets > MAX_TARGETS:
        raise UsageError(
            f"--step {args.step} with {len(directions)} directions: {targets:,} targets; expected at most "
            f"{MAX_TARGETS:,} (a coarser grid or fewer directions)"
        )
    most_samples = MAX_SAMPLE_BYTES // (8 * problem.arm.dof)  # random configurations held at once
    limits = {"restarts": (0, MAX_RESTARTS), "chunk": (1, None), "seeds": (0, most_samples), "check": (0, most_samples)}
    for name, (low, high) in limits.items():
        value = getattr(args, name)
        if value < low or (high is not None and value > high):
            more = "" if high is None else f" and <= {high:,}"
            raise UsageError(f"--{name} {value}: expected a whole number >= {low}{more}")
    if args.scheduler is not None:
        from .parallel import check_scheduler

        check_scheduler(args.scheduler)
    workers = _workers(args)
    out = Path(args.out) if args.out else Path("results") / f"{problem.name}_workspace"
    check_writable(out)
    spec = ws.MapSpec.of(problem, args.step, directions, {"restarts": args.restarts}, seeds=args.seeds)
    from .planners.qp import QPOptions

    QPOptions(**spec.options)  # bad options: exit 2 before any work
    t0 = time.perf_counter()
    chunks = ws.chunks(spec, args.chunk)
    t1 = time.perf_counter()
    with _bar(len(chunks), f"workspace {problem.name}") as bar:
        parts = run_chunks(ws.solve_chunk, chunks, workers, args.scheduler, on_done=lambda i: bar.update())
    t2 = time.perf_counter()
    wmap = ws.WorkspaceMap.assemble(spec, parts).with_statics(problem).with_scene(problem)
    summary = wmap.summary()
    summary.update(
        {
            "problem": str(problem.path) if problem.path else problem.name,
            "workers": workers,
            "scheduler": args.scheduler,
            "chunk": args.chunk,
            "chunks": len(chunks),
            "seed_time_s": t1 - t0,
            "solve_time_s": t2 - t1,
            "problems_per_s": len(wmap.reached) / (t2 - t1),
        }
    )
    if args.check:
        summary["forward_check"] = ws.forward_check(wmap, args.check)
    files = ws.workspace_files(wmap, out, summary)
    if not args.no_plots:
        from . import plots

        title = f"{problem.name}: {problem.arm.describe()}, step {args.step:g} m, {len(directions)} direction(s)"
        files[out / "workspace.png"] = plots.png_bytes(plots.workspace_figure(wmap, title))
    write_atomically(files)
    print(f"{problem.name}: {problem.arm.describe()}")
    print(
        f"{summary['points']} points x {len(directions)} directions = {summary['problems']} problems in "
        f"{summary['solve_time_s']:.1f} s on {workers} worker(s) ({summary['problems_per_s']:.0f} per s)"
    )
    print(
        f"reachable volume {summary['reachable_volume_m3']:.3f} m^3, dexterous volume "
        f"{summary['dexterous_volume_m3']:.3f} m^3 (lower bounds); coverage per direction: "
        + ", ".join(f"{c:.2f}" for c in summary["coverage_per_direction"])
    )
    if "clear_volume_m3" in summary:
        print(
            f"clear volume {summary['clear_volume_m3']:.3f} m^3 ({summary['clear_reached']} reached poses whose "
            f"configuration keeps the scene's margin of {summary['margin_m']:g} m; the map itself is planned "
            "blind to the scene)"
        )
    if "holdable_volume_m3" in summary:
        print(
            f"holdable volume {summary['holdable_volume_m3']:.3f} m^3 (reached poses whose configuration the cables "
            f"hold within {problem.cables.max_tension:g} N)"
        )
    if args.check:
        fc = summary["forward_check"]
        print(
            f"forward check: {fc['cells_reached']} / {fc['cells_hit']} cells hit by {fc['samples']} random "
            f"configurations reached ({100 * fc['fraction_reached']:.2f} %)"
        )
    print(f"wrote {len(files)} files under {out}/")
    return EXIT_OK


def _solve_one(task: dict) -> dict:
    """One problem file of a batch, in any process: plan, verify, write its results, report."""
    from .planners import solve
    from .problem import load_problem
    from .results import write_results

    problem = load_problem(task["problem"])
    traj = solve(problem, task["planner"], **task["options"])
    write_results(traj, task["out"])
    s = traj.summary
    return {
        "problem": task["problem"],
        "out": task["out"],
        "status": traj.status.value,
        "max_pos_err_m": s["max_pos_err_m"],
        "max_dir_err_deg": s["max_dir_err_deg"],
        "solve_time_s": s["solve_time_s"],
        "message": s["message"],
    }


def cmd_batch(args) -> int:
    from .planners import planner_options
    from .problem import load_problem
    from .results import to_json, write_atomically

    options = _parse_options(args.planner, args.option or [])
    planner_options(args.planner, **options)
    problems = [load_problem(p) for p in args.problems]  # every file checked before any work
    names = [p.name for p in problems]
    if len(set(names)) != len(names):
        raise UsageError(
            f"two problem files share a name ({sorted(n for n in names if names.count(n) > 1)[0]}); "
            "their result folders would collide"
        )
    out = Path(args.out) if args.out else Path("results") / "batch"
    check_writable(out)
    tasks = [
        {"problem": str(p.path), "planner": args.planner, "options": options, "out": str(out / p.name / args.planner)}
        for p in problems
    ]
    workers = min(_workers(args), len(tasks))
    from .parallel import check_scheduler, run_chunks

    if args.scheduler is not None:
        check_scheduler(args.scheduler)

    with _bar(len(tasks), "batch") as bar:
        rows = run_chunks(_solve_one, tasks, workers, args.scheduler, on_done=lambda i: bar.update())
    write_atomically({out / "batch.json": to_json({"planner": args.planner, "results": rows})})
    head = ["problem", "status", "max pos err [m]", "max dir err [deg]", "time [s]"]
    table = [
        [
            Path(r["problem"]).stem,
            r["status"],
            _fmt(r["max_pos_err_m"]),
            _fmt(r["max_dir_err_deg"]),
            _fmt(r["solve_time_s"]),
        ]
        for r in rows
    ]
    widths = [max(len(str(r[i])) for r in [head, *table]) for i in range(len(head))]
    for r in [head, ["-" * w for w in widths], *table]:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)))
    missed = [r for r in rows if r["status"] != "ok"]
    for r in missed:
        print(f"{Path(r['problem']).stem}: {r['status']}: {r['message']}")
    print(f"wrote {len(rows)} result folders and {out / 'batch.json'}")
    return EXIT_PLAN if missed else EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="eqplan",
        description="Plan joint trajectories for cable-driven segmented hyper-redundant arms "
        "(paper's resolved-rate method, limit-exact QP, whole-trajectory NLP), verified on the 2Nn-axis chain.",
        epilog="exit codes: 0 success; 1 a plan misses its tolerance or a target is unreachable "
        "(files still written); 2 bad input (nothing written)",
    )
    ap.add_argument("--version", action="version", version=f"eqplan {__version__}")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log more (-v info, -vv debug)")
    sub = ap.add_subparsers(dest="command", required=True)
    problem_help = "problem file (TOML, see problems/); default: the paper's arc, packaged with eqplan"

    p = sub.add_parser("info", help="describe a problem: the arm, its limits, the task")
    p.add_argument("problem", nargs="?", help=problem_help)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("solve", help="plan a problem and write trajectory.csv and summary.json")
    p.add_argument("problem", nargs="?", help=problem_help)
    p.add_argument("--planner", choices=PLANNER_NAMES, default="qp", help="default: qp")
    p.add_argument("--out", help="output folder; default results/<problem>/<planner>/")
    p.add_argument(
        "-o",
        "--option",
        action="append",
        metavar="KEY=VALUE",
        help="planner option, repeatable (e.g. -o solver=osqp)",
    )
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("compare", help="run every planner on a problem: table, figures and files")
    p.add_argument("problem", nargs="?", help=problem_help)
    p.add_argument("--out", help="output folder; default results/<problem>/")
    p.add_argument(
        "--planners",
        help="comma-separated planners (default: rr,qp,nlp; with a scene also qp-blind: qp with -o scene=false)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("export-urdf", help="write the arm (all 2Nn axes, mimic joints, limits) as URDF")
    p.add_argument("problem", nargs="?", help=problem_help)
    p.add_argument("-o", "--output", help="URDF file to write (default: standard output)")
    p.set_defaults(func=cmd_export_urdf)

    p = sub.add_parser("workspace", help="workspace and dexterity map of the problem's arm (Dask)")
    p.add_argument("problem", nargs="?", help=problem_help + "; its task is ignored")
    p.add_argument("--step", type=float, default=0.2, help="grid spacing in m (default 0.2)")
    p.add_argument("--directions", type=int, default=6, help="tip directions spread over the sphere (default 6)")
    p.add_argument("--direction", help="one tip direction x,y,z instead")
    p.add_argument("--restarts", type=int, default=0, help="random restarts per target (default 0)")
    p.add_argument("--seeds", type=int, default=2_000_000, help="random configurations binned into seeds")
    p.add_argument("--check", type=int, default=2_000_000, help="random configurations of the forward check (0: none)")
    p.add_argument("--workers", type=int, help="worker processes (default: the cores; 1: no Dask)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--chunk", type=int, default=256, help="problems per Dask task (default 256)")
    p.add_argument("--out", help="output folder; default results/<problem>_workspace/")
    p.add_argument("--no-plots", action="store_true", help="skip the figure")
    p.set_defaults(func=cmd_workspace)

    p = sub.add_parser("batch", help="plan many problem files in parallel (Dask), one table of all")
    p.add_argument("problems", nargs="+", help="problem files")
    p.add_argument("--planner", choices=PLANNER_NAMES, default="qp", help="default: qp")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE", help="planner option, repeatable")
    p.add_argument("--workers", type=int, help="worker processes (default: the cores; 1: no Dask)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler")
    p.add_argument("--out", help="output folder; default results/batch/ (one folder per problem)")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("animate", help="GIF of the arm following a solved trajectory")
    p.add_argument("folder", help="a result folder (trajectory.csv and summary.json)")
    p.add_argument("-o", "--output", help="GIF to write (default: FOLDER/animation.gif)")
    p.add_argument("--fps", type=float, help="frames per second (default: real time)")
    p.set_defaults(func=cmd_animate)

    p = sub.add_parser("view", help="one offline HTML page: the arm, the scene and the motion in 3D (viser)")
    p.add_argument("folder", help="a result folder of 'eqplan solve' (or one planner's folder of 'compare')")
    p.add_argument("-o", "--output", help="HTML file to write (default: FOLDER/view.html)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("cache", help="the disk cache of compiled models: where it is, how big; --clear empties it")
    p.add_argument("--clear", action="store_true", help="remove every compiled model from the cache")
    p.set_defaults(func=cmd_cache)

    p = sub.add_parser("export-ros", help="the motion as a ROS 2 JointTrajectory in one MCAP file")
    p.add_argument("folder", help="a result folder with a motion.csv")
    p.add_argument("-o", "--output", required=True, help="MCAP file to write")
    p.add_argument("--cables", action="store_true", help="a second topic with the cables (and their tensions)")
    p.set_defaults(func=cmd_export_ros)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the module docstring)."""
    install_handlers()
    try:
        args = build_parser().parse_args(argv)
        level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
        logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
        return args.func(args)
    except EqplanError as exc:
        print(f"eqplan: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # the reader took what it wanted; no more output, and none at exit's flush
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_PIPE
    except OSError as exc:  # the file system refused (a full disk, a folder made read-only meanwhile)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"eqplan: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except Terminated:
        settle()
        print("eqplan: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        settle()
        print("eqplan: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def run() -> None:
    """The ``eqplan`` command: :func:`main`, then exit with its code.

    An interrupted run exits with 130 or 143 itself (after the exit handlers): a Ctrl-C that arrived
    while an extension module ran Python code of its own during its import (CasADi's) leaves CPython
    marked as ended by an unhandled ``KeyboardInterrupt``, and it would kill itself with SIGINT at exit
    although :func:`main` handled it.
    """
    code = main()
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        import atexit

        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
