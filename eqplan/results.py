"""Result files (ARM.md section 5): ``trajectory.csv`` and ``summary.json``.

Files are written to temporary names in the target folder and renamed into
place only when all of them are complete, so a failed or interrupted run
never leaves a half-written result.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .interrupt import deferred
from .planners.base import Trajectory


def csv_header(segments: int, cables: list[str] | None = None, clearance: bool = False) -> list[str]:
    """The column names of ``trajectory.csv`` for an arm of ``segments`` segments (its cables, its clearance)."""
    idx = range(1, segments + 1)
    return (
        ["node", "t", "px", "py", "pz", "ax", "ay", "az"]
        + [f"pitch_{i}" for i in idx]
        + [f"yaw_{i}" for i in idx]
        + [f"beta_{i}" for i in idx]
        + [f"alpha_{i}" for i in idx]
        + ["pos_err_m", "dir_err_deg"]
        + (["clearance_m"] if clearance else [])
        + list(cables or [])
    )


def motion_header(segments: int, cables: list[str] | None = None, tensions: bool = False) -> list[str]:
    """The column names of ``motion.csv`` (ARM.md sections 8, 9 and 10)."""
    idx = range(1, segments + 1)
    names = list(cables or [])
    return (
        ["t", "phase"]
        + [f"pitch_{i}" for i in idx]
        + [f"yaw_{i}" for i in idx]
        + [f"pitch_rate_{i}" for i in idx]
        + [f"yaw_rate_{i}" for i in idx]
        + names
        + [n.replace("cable_", "cable_rate_", 1) for n in names]
        + ([n.replace("cable_", "tension_", 1) for n in names] if tensions else [])
    )


def _cable_names(traj: Trajectory) -> list[str]:
    """The cable columns of ``trajectory.csv``, then the tension columns (ARM.md sections 9 and 10)."""
    from .statics import tension_names

    c = traj.problem.cables
    return [] if c is None else c.names(traj.problem.arm.segments) + tension_names(traj.problem)


def trajectory_csv(traj: Trajectory) -> str:
    """The text of ``trajectory.csv``: one row per node, angles in [rad], full precision."""
    tg, n = traj.problem.targets, traj.problem.arm.segments
    beta, alpha = traj.equivalent
    cables = traj.cables
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    clear = traj.measured.clearance_m
    w.writerow(csv_header(n, _cable_names(traj), clear is not None))
    for k in range(tg.nodes):
        row = [tg.times[k], *tg.positions[k], *tg.directions[k]]
        row += [*traj.active[k, :, 0], *traj.active[k, :, 1], *beta[k], *alpha[k]]
        row += [traj.measured.pos_err_m[k], traj.measured.dir_err_deg[k]]
        if clear is not None:
            row.append(clear[k])
        if cables is not None:
            row += list(cables[k])
        if traj.measured.tensions is not None:
            row += list(traj.measured.tensions[k])
        w.writerow([k] + [repr(float(v)) for v in row])
    return buf.getvalue()


def motion_csv(traj: Trajectory) -> str:
    """The text of ``motion.csv``: one row per sample, angles [rad], rates [rad/s], cables [m], [m/s]."""
    m, n = traj.motion, traj.problem.arm.segments
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(motion_header(n, m.cable_names, m.tensions is not None))
    cols = [m.active[:, :, 0], m.active[:, :, 1], m.rates[:, :, 0], m.rates[:, :, 1]]
    if m.cables is not None:
        cols += [m.cables, m.cable_rates]
    if m.tensions is not None:
        cols.append(m.tensions)
    body = np.hstack([m.t[:, None], *cols])
    for phase, row in zip(m.phase, body, strict=True):
        w.writerow([repr(float(row[0])), phase] + [repr(float(v)) for v in row[1:]])
    return buf.getvalue()


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite(obj):
    """JSON has no NaN/inf: map them to None (never expected, but never invalid JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def to_json(data) -> str:
    """Pretty, strict JSON text of ``data`` (numpy values converted)."""
    return json.dumps(_finite(json.loads(json.dumps(data, default=_json_default))), indent=2, allow_nan=False) + "\n"


def _default_mode() -> int:
    """The mode a plain ``open(..., "w")`` would give (0o666 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


#: The manifest of a result folder, written last: the name, size and SHA-256 of every file of the run.
MANIFEST = "manifest.json"
#: The files of one result (ARM.md section 5 and 8); a new result replaces all of them, and a folder's
#: files that its manifest does not list are not part of its result.
RESULT_FILES = ("trajectory.csv", "summary.json", "motion.csv")


def manifest_text(files: dict[str, bytes]) -> str:
    """The manifest of a folder's result files ``{name: bytes}``."""
    from . import __version__

    listed = {name: {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()} for name, data in files.items()}
    return to_json({"written_by": f"eqplan {__version__}", "files": listed})


def write_atomically(files: dict[Path, str | bytes]) -> None:
    """Write every ``path: text or bytes`` to a temporary file beside it, then rename all into place.

    A folder that gets a ``trajectory.csv`` is a result folder: it also gets a :data:`MANIFEST` of its
    files, and its result is replaced as a whole.  While SIGINT and SIGTERM are held, the old manifest
    is removed first, the files are renamed into place, the old result files that the new result does
    not have (a ``motion.csv``) are removed, and the new manifest is renamed into place last.  Only a
    process killed outright (SIGKILL, power) can leave a mix, and that folder then has no manifest or
    one that does not match its files: :func:`eqplan.result_folder.read_result_folder` refuses it.
    """
    data = {Path(p): (c.encode("utf-8") if isinstance(c, str) else c) for p, c in files.items()}
    folders = {p.parent for p in data if p.name == "trajectory.csv"}
    manifests = {}
    for folder in folders:
        own = {p.name: b for p, b in data.items() if p.parent == folder and p.name in RESULT_FILES}
        manifests[folder / MANIFEST] = manifest_text(own).encode("utf-8")
    temps, last = [], []
    try:
        for path, content in [*data.items(), *manifests.items()]:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            (last if path in manifests else temps).append((tmp, path))
            with os.fdopen(fd, "wb") as fh:
                fh.write(content)
            os.chmod(tmp, _default_mode())  # mkstemp makes files private
        with deferred():  # all renamed, or none: a Ctrl-C waits for the last rename
            for folder in folders:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(folder / MANIFEST)
            for tmp, path in temps:
                os.replace(tmp, path)
            for folder in folders:
                for name in RESULT_FILES:
                    if folder / name not in data:
                        with contextlib.suppress(FileNotFoundError):
                            os.unlink(folder / name)
            for tmp, path in last:
                os.replace(tmp, path)
    finally:
        for tmp, _ in temps + last:
            if os.path.exists(tmp):
                os.unlink(tmp)


@contextlib.contextmanager
def write_file_atomically(path):
    """A temporary file name beside ``path`` for a writer that takes a file name (a GIF, a page, an MCAP
    file); renamed onto ``path`` when the block ends without error, removed otherwise.

    Yields the temporary path (a :class:`str`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, _default_mode())  # mkstemp makes files private
        with deferred():
            os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def result_files(traj: Trajectory, out_dir) -> dict[Path, str]:
    """``{path: text}`` of ``trajectory.csv``, ``summary.json`` and (with a motion) ``motion.csv``."""
    out = Path(out_dir)
    files = {out / "trajectory.csv": trajectory_csv(traj), out / "summary.json": to_json(traj.summary)}
    if traj.motion is not None:
        files[out / "motion.csv"] = motion_csv(traj)
    return files


def write_results(traj: Trajectory, out_dir) -> dict[str, Path]:
    """Write ``trajectory.csv``, ``summary.json`` and ``motion.csv`` of ``traj`` into ``out_dir``."""
    files = result_files(traj, out_dir)
    write_atomically(files)
    return {p.name: p for p in files}


def read_trajectory_csv(path) -> dict[str, np.ndarray]:
    """Columns of a ``trajectory.csv`` (or ``motion.csv``) as arrays by header name: floats, or
    strings for the ``phase`` column (:func:`eqplan.result_folder.read_columns`, which checks the file)."""
    from .result_folder import read_columns

    return read_columns(path)


def default_out_dir(problem_name: str, planner: str, root="results") -> Path:
    """``results/<problem>/<planner>/``."""
    return Path(root) / problem_name / planner
