"""Shared fixtures and helpers of the test suite."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# Each of the suite's workers (-n auto: one per core) computes with one OpenMP and one BLAS thread, so that
# the workers do not oversubscribe the cores (as eqplan.parallel.WORKER_ENV does for Dask's workers; on
# 2 cores the warm suite took 77 s instead of 81 s).  Set before numpy (and its BLAS) is first imported.
if "numpy" not in sys.modules:
    for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402
import pytest
from hypothesis import settings

import eqplan
from eqplan.problem import problem_from_dict

#: The repository's copy of the paper's problem, found from this file (tests run from any folder).
ROOT = Path(__file__).resolve().parent.parent
PAPER = str(ROOT / "problems" / "paper_arc.toml")


@pytest.fixture(scope="session")
def paper():
    return eqplan.load_problem(PAPER)


def random_active(rng: np.random.Generator, arm, count: int, limit: float | None = None) -> np.ndarray:
    """(count, N, 2) active angles uniform in the box (or in +/- limit) [rad]."""
    lim = arm.joint_limit if limit is None else limit
    return rng.uniform(-lim, lim, size=(count, arm.segments, 2))


def make_problem(segments=2, joints=3, lengths=0.1, limit_deg=15.0, task=None, start="straight"):
    """A Problem from keyword values, through the same checks as a file."""
    if task is None:
        task = {
            "kind": "waypoints",
            "points": [[0.05, 0.02, segments * joints * 0.1 - 0.03]],
            "direction": [0.3, 0.1, 1.0],
            "node_time": 0.1,
        }
    data = {
        "arm": {
            "segments": segments,
            "joints_per_segment": joints,
            "link_length": lengths,
            "joint_limit_deg": limit_deg,
        },
        "start": {"active_deg": start},
        "task": task,
    }
    return problem_from_dict(data, name=f"test_{segments}x{joints}")


def write_waypoints(path, segments, joints, points, directions, link=0.1, limit_deg=15.0, node_time=0.1):
    """Write a waypoints problem file with every coordinate to full precision; returns ``path``."""

    def vectors(rows):
        return ", ".join("[" + ", ".join(f"{float(v):.17g}" for v in row) + "]" for row in rows)

    path.write_text(
        f"[arm]\nsegments = {segments}\njoints_per_segment = {joints}\nlink_length = {link}\n"
        f"joint_limit_deg = {limit_deg}\n"
        f'[task]\nkind = "waypoints"\npoints = [{vectors(points)}]\ndirections = [{vectors(directions)}]\n'
        f"node_time = {node_time}\n"
    )
    return path


# Property tests draw the same examples on every run (CI must not flake); a
# developer can explore further with HYPOTHESIS_PROFILE=explore.
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


#: The test files that cost the most (CPU seconds, measured), heaviest first.  The suite runs with
#: ``--dist loadfile`` (pyproject's addopts): each file on one worker, so that the models of a file's
#: arms are compiled once, not by both workers at the same time (a fresh cache: 183 CPU-s instead of
#: 202).  The heavy files are handed out first, and the light ones fill in at the end.
HEAVY_FIRST = (
    "test_workspace.py",
    "test_openings.py",
    "test_scene.py",
    "test_hardening.py",
    "test_planners.py",
    "test_statics.py",
    "test_constraints.py",
)


def pytest_collection_modifyitems(items):
    order = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: order.get(Path(str(item.fspath)).name, len(order)))  # stable: in-file order kept
