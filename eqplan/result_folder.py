"""Reading a result folder back (what ``eqplan solve`` and ``compare`` write), checked before use.

The commands that turn a plan into something else (``animate``, ``view``,
``export-ros``) read a folder's ``summary.json``, ``trajectory.csv`` and
``motion.csv`` through :func:`read_result_folder`.  Every value is checked
against what the writer promises (ARM.md sections 5 and 8): the columns of
the problem's arm, finite numbers, times from 0 strictly increasing, angles
of a real joint, one of the two phases.  A damaged or foreign file is a
:class:`ResultFolderError` naming the file and what is wrong, before any
work is done on it.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import EqplanError

#: Largest file read back [bytes]: a motion of 10 segments sampled every 1 ms for an hour is ~2 GB;
#: 512 MB is a day of samples of the paper's arm at 10 ms, and keeps a damaged file from filling memory.
MAX_FILE_BYTES = 512 * 1024 * 1024
#: Largest time in a motion [s] (a week): a larger one is a damaged file, not a motion.
MAX_MOTION_TIME_S = 7 * 24 * 3600.0
#: Largest |angle| [rad] accepted: a joint angle beyond a full turn is not an active angle of this arm.
MAX_ANGLE_RAD = 2 * math.pi
#: Largest |rate| [rad/s] accepted (1,000 turns per second).
MAX_RATE_RAD_S = 2000 * math.pi
PHASES = ("approach", "task")


class ResultFolderError(EqplanError, ValueError):
    """A result folder, or one of its files, that cannot be used; the message names the file."""


@dataclass
class MotionRows:
    """The rows of a ``motion.csv`` (ARM.md section 8), checked."""

    t: np.ndarray
    """(S,) times [s], from 0, strictly increasing."""
    phase: np.ndarray
    """(S,) ``"approach"`` or ``"task"``."""
    active: np.ndarray
    """(S, N, 2) active angles [rad]."""
    rates: np.ndarray
    """(S, N, 2) their rates [rad/s]."""
    columns: dict[str, np.ndarray]
    """Every column by its header name (cables, cable rates, tensions where present)."""


@dataclass
class ResultFolder:
    """A result folder read back: the problem it solved, its nodes and its motion."""

    folder: Path
    problem: object
    """The :class:`eqplan.Problem` named by ``summary.json``."""
    summary: dict
    active: np.ndarray
    """(nodes, N, 2) active angles of ``trajectory.csv`` [rad]."""
    trajectory: dict[str, np.ndarray]
    """Every column of ``trajectory.csv`` by name."""
    motion: MotionRows | None
    """The rows of ``motion.csv``, or None when the folder has none."""


def _fail(path: Path, message: str):
    raise ResultFolderError(f"{path}: {message}")


def read_columns(path: Path) -> dict[str, np.ndarray]:
    """Columns of a CSV file written by eqplan, by header name: floats, strings for ``phase``.

    Raises :class:`ResultFolderError` for a file that is not a regular file, too large, not UTF-8,
    ragged, or with a value that is not a number.
    """
    path = Path(path)
    if not path.is_file():
        _fail(path, "not found (or not a regular file)")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        _fail(path, f"{size} bytes; expected at most {MAX_FILE_BYTES}")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as exc:
        _fail(path, f"not a CSV file of eqplan's ({exc})")
    if len(rows) < 2:
        _fail(path, "expected a header and at least one row")
    header = rows[0]
    if len(set(header)) != len(header):
        _fail(path, "a column name appears twice in the header")
    width = len(header)
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != width:
            _fail(path, f"line {k} has {len(row)} values, the header {width}")
    body = np.array(rows[1:], dtype=object)
    out = {}
    for i, name in enumerate(header):
        if name == "phase":
            out[name] = body[:, i].astype(str)
            continue
        try:
            out[name] = body[:, i].astype(float)
        except ValueError:
            bad = next(v for v in body[:, i] if not _is_float(v))
            _fail(path, f"column {name!r}: {bad!r} is not a number")
    return out


def _is_float(text) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def angle_columns(cols: dict[str, np.ndarray], segments: int, path: Path, prefix: str = "") -> np.ndarray:
    """(rows, N, 2) from the ``pitch_{prefix}i`` and ``yaw_{prefix}i`` columns; a missing one is an error."""
    names = [f"{axis}_{prefix}{i}" for i in range(1, segments + 1) for axis in ("pitch", "yaw")]
    missing = [n for n in names if n not in cols]
    if missing:
        _fail(path, f"column {missing[0]!r} missing for a {segments}-segment arm")
    return np.stack([cols[n] for n in names], axis=-1).reshape(len(cols[names[0]]), segments, 2)


def _finite_within(path: Path, what: str, values: np.ndarray, bound: float, unit: str) -> None:
    if not np.all(np.isfinite(values)):
        _fail(path, f"{what} must be finite numbers")
    if values.size and np.abs(values).max() > bound:
        _fail(path, f"{what} reach {np.abs(values).max():.4g} {unit}; expected at most {bound:.4g} {unit}")


def read_motion(path: Path, segments: int) -> MotionRows:
    """The checked rows of a ``motion.csv`` of an arm of ``segments`` segments."""
    cols = read_columns(path)
    for name in ("t", "phase"):
        if name not in cols:
            _fail(path, f"column {name!r} missing; expected a motion.csv written by eqplan")
    t = cols["t"]
    if not np.all(np.isfinite(t)):
        _fail(path, "times must be finite numbers")
    if t[0] != 0.0:
        _fail(path, f"the first time is {float(t[0]):g} s; expected 0")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        _fail(path, f"times must increase: row {k + 2} ({float(t[k + 1]):g} s) follows {float(t[k]):g} s")
    if t[-1] > MAX_MOTION_TIME_S:
        _fail(path, f"the motion lasts {t[-1]:.4g} s; expected at most {MAX_MOTION_TIME_S:g} s")
    bad = sorted(str(p) for p in set(cols["phase"]) - set(PHASES))
    if bad:
        _fail(path, f"phase {bad[0]!r}; expected one of {', '.join(PHASES)}")
    active = angle_columns(cols, segments, path)
    rates = angle_columns(cols, segments, path, prefix="rate_")
    _finite_within(path, "angles", active, MAX_ANGLE_RAD, "rad")
    _finite_within(path, "rates", rates, MAX_RATE_RAD_S, "rad/s")
    for name, values in cols.items():
        if name not in ("t", "phase") and not np.all(np.isfinite(values)):
            _fail(path, f"column {name!r} must hold finite numbers")
    return MotionRows(t, cols["phase"], active, rates, cols)


def _find_problem(folder: Path, path: Path, name) -> Path:
    """The problem file of a summary whose recorded path does not exist from here: a relative path
    taken from a folder above the results (written from another working folder), or the packaged copy
    of a packaged problem (results moved to another machine); else the recorded path (an error later)."""
    from .problem import packaged_problem

    if not path.is_absolute():
        for parent in folder.resolve().parents:
            if (parent / path).is_file():
                return parent / path
    packaged = packaged_problem(name) if isinstance(name, str) and name.isidentifier() else None
    return packaged if packaged is not None and packaged.is_file() else path


def read_result_folder(folder, need_motion: bool = False) -> ResultFolder:
    """Read and check a result folder written by ``eqplan solve`` (or one planner's folder of ``compare``).

    need_motion: a folder without ``motion.csv`` is an error.
    Raises :class:`ResultFolderError` (or :class:`eqplan.ProblemError` for the problem file it names).
    """
    from .problem import load_problem

    folder = Path(folder)
    if not folder.is_dir():
        _fail(folder, "not found, or not a folder; expected a folder written by 'eqplan solve' or 'eqplan compare'")
    summary_path, csv_path, motion_path = folder / "summary.json", folder / "trajectory.csv", folder / "motion.csv"
    if not summary_path.exists() and (folder / "comparison.json").is_file():
        runs = sorted(p.name for p in folder.iterdir() if (p / "summary.json").is_file())
        _fail(folder, f"a comparison's folder; give one planner's folder: {', '.join(str(folder / r) for r in runs)}")
    for path in (summary_path, csv_path) + ((motion_path,) if need_motion else ()):
        if not path.is_file():
            _fail(path, "not found; expected a folder written by 'eqplan solve' or 'eqplan compare'")
    if summary_path.stat().st_size > MAX_FILE_BYTES:
        _fail(summary_path, "too large for a summary")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
        problem_path = Path(summary["problem"])
    except (ValueError, KeyError, TypeError) as exc:
        _fail(summary_path, f"unreadable or without a 'problem' key ({exc})")
    if not problem_path.is_file():
        problem_path = _find_problem(folder, problem_path, summary.get("problem_name", ""))
    problem = load_problem(problem_path)
    n = problem.arm.segments
    cols = read_columns(csv_path)
    active = angle_columns(cols, n, csv_path)
    if len(active) != problem.targets.nodes:
        _fail(csv_path, f"{len(active)} rows, the problem has {problem.targets.nodes} nodes")
    _finite_within(csv_path, "angles", active, MAX_ANGLE_RAD, "rad")
    motion = read_motion(motion_path, n) if motion_path.is_file() else None
    check_manifest(folder)  # after the values: a damaged file is named by what is wrong in it
    return ResultFolder(folder, problem, summary, active, cols, motion)


def check_manifest(folder: Path) -> set[str]:
    """The result files that ``folder``'s manifest lists, each checked against its size and SHA-256:
    a folder whose files are not all from one run (an interrupted write, a file edited or replaced
    by hand) is a :class:`ResultFolderError`; so is a result file that the manifest does not list."""
    from .results import MANIFEST, RESULT_FILES

    path = folder / MANIFEST
    if not path.is_file():
        _fail(
            path,
            "not found: the folder was written by an interrupted run or by an eqplan without manifests; solve again",
        )
    if path.stat().st_size > 1 << 20:
        _fail(path, "too large for a manifest")
    try:
        files = json.loads(path.read_text(encoding="utf-8"))["files"]
        listed = {str(name): (int(v["bytes"]), str(v["sha256"])) for name, v in files.items()}
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        _fail(path, f"unreadable ({exc})")
    for name, (size, digest) in listed.items():
        if name not in RESULT_FILES:
            _fail(path, f"lists {name!r}; expected only {', '.join(RESULT_FILES)}")
        f = folder / name
        if not f.is_file() or f.stat().st_size != size:
            _fail(f, f"not the file of this folder's manifest (expected {size} bytes): the result is mixed")
        h = hashlib.sha256()
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        if h.hexdigest() != digest:
            _fail(f, "not the file of this folder's manifest (its SHA-256 differs): the result is mixed")
    for name in RESULT_FILES:
        if name not in listed and (folder / name).exists():
            _fail(folder / name, "not part of this folder's result (its manifest does not list it)")
    return set(listed)
