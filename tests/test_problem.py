"""Problem files: the paper's file, and one clear error per kind of bad input."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import eqplan
from eqplan.problem import packaged_problem, problem_from_dict

from .conftest import PAPER, ROOT

BASE = tomllib.loads(Path(PAPER).read_text())


def test_paper_file_and_packaged_copy_are_identical():
    assert Path(PAPER).read_bytes() == packaged_problem().read_bytes()


def test_paper_arc_targets(paper):
    tg = paper.targets
    assert tg.nodes == 101
    np.testing.assert_allclose(tg.positions[0], [0.35, 0.25, 1.45], atol=1e-15)
    # after 100 deg about +z the radius vector (0, 0.3, 0) becomes 0.3 (-sin 100, cos 100, 0)
    end = np.array([0.35, -0.05, 1.45]) + 0.3 * np.array([-np.sin(np.radians(100)), np.cos(np.radians(100)), 0])
    np.testing.assert_allclose(tg.positions[-1], end, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(tg.positions - [0.35, -0.05, 1.45], axis=1), 0.3, atol=1e-15)
    np.testing.assert_allclose(tg.directions, np.tile([1.0, 0, 0], (101, 1)))
    np.testing.assert_allclose(tg.times[-1], 10.0)
    assert paper.arm.segments == 5 and paper.arm.joints_per_segment == 6
    np.testing.assert_array_equal(paper.start, np.zeros((5, 2)))


def toml_dumps(data: dict) -> str:
    """A minimal TOML writer for the test files (tables of scalars, strings and lists)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, float) and np.isnan(v):
            return "nan"
        if isinstance(v, float) and np.isinf(v):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    out = []
    for table, keys in data.items():
        out.append(f"[{table}]")
        out += [f"{k} = {value(v)}" for k, v in keys.items()]
    return "\n".join(out) + "\n"


def edited(edit) -> dict:
    data = copy.deepcopy(BASE)
    edit(data)
    return data


def _set(table, key, val):
    def f(d):
        d[table][key] = val

    return f


def _del(table, key=None):
    def f(d):
        if key is None:
            del d[table]
        else:
            del d[table][key]

    return f


def _waypoints(**keys):
    def f(d):
        d["task"] = {"kind": "waypoints", "node_time": 0.1, **keys}

    return f


BAD = {
    "missing arm table": (_del("arm"), r"\[arm\]: missing table"),
    "unknown table": (lambda d: d.update(extra={"a": 1}), r"\[extra\]: unknown table"),
    "typo in a key": (lambda d: d["arm"].update(segmnets=5), r"arm\.segmnets: unknown key"),
    "missing key": (_del("task", "nodes"), r"\[task\] nodes: missing"),
    "zero segments": (_set("arm", "segments", 0), r"\[arm\] segments: expected an integer >= 1 and <= 200, found 0"),
    "fractional segments": (
        _set("arm", "segments", 2.5),
        r"\[arm\] segments: expected an integer >= 1 and <= 200, found 2.5",
    ),
    "zero joints": (_set("arm", "joints_per_segment", 0), r"joints_per_segment: expected an integer >= 1"),
    "negative link": (_set("arm", "link_length", -0.1), r"link_length: expected a number > 0, found -0.1"),
    "wrong number of links": (
        _set("arm", "link_length", [0.1, 0.1]),
        r"link_length: expected a list of exactly 5",
    ),
    "link not a number": (
        _set("arm", "link_length", "long"),
        r"link_length: expected a number, found 'long'",
    ),
    "zero limit": (_set("arm", "joint_limit_deg", 0.0), r"joint_limit_deg: expected a number > 0"),
    "limit 90": (_set("arm", "joint_limit_deg", 90.0), r"joint_limit_deg: expected a number < 90"),
    "nan": (_set("task", "node_time", float("nan")), r"node_time: expected a finite number, found nan"),
    "inf": (_set("task", "center", [0.0, float("inf"), 1.0]), r"center: expected a finite number"),
    "short vector": (_set("task", "center", [0.0, 1.0]), r"center: expected a list of 3 numbers"),
    "zero normal": (_set("task", "normal", [0.0, 0.0, 0.0]), r"normal: expected a non-zero vector"),
    "zero direction": (_set("task", "direction", [0.0, 0.0, 0.0]), r"direction: expected a non-zero vector"),
    "radius parallel to normal": (
        _set("task", "radius_vector", [0.0, 0.0, 0.3]),
        r"radius_vector: must not be parallel",
    ),
    "one node": (_set("task", "nodes", 1), r"nodes: expected an integer >= 2 and <= 1000000, found 1"),
    "zero node time": (_set("task", "node_time", 0.0), r"node_time: expected a number > 0"),
    "tiny node time": (_set("task", "node_time", 1e-300), r"node_time: expected a node time of at least 1e-06 s"),
    "bad angle range": (_set("task", "angle_deg", [0.0]), r"angle_deg: expected \[start, end\]"),
    "unknown task kind": (
        _set("task", "kind", "spline"),
        r"\[task\] kind: expected one of 'arc', 'waypoints', found 'spline'",
    ),
    "task kind a list": (_set("task", "kind", ["arc"]), r"\[task\] kind: expected one of 'arc', 'waypoints'"),
    "task kind a number": (_set("task", "kind", 3), r"\[task\] kind: expected one of 'arc', 'waypoints', found 3"),
    "huge segments": (_set("arm", "segments", 10**12), r"segments: expected an integer >= 1 and <= 200"),
    "float segments": (_set("arm", "segments", 1e20), r"segments: expected an integer >= 1 and <= 200"),
    "too many links": (
        lambda d: d["arm"].update(segments=20, joints_per_segment=101, link_length=0.001),
        r"joints_per_segment: expected segments x joints_per_segment <= 2000 links, found 2020",
    ),
    "start outside limits": (
        _set("start", "active_deg", [[0, 0], [0, 0], [0, 16.0], [0, 0], [0, 0]]),
        r"active_deg: segment 3 yaw is 16 deg, outside the box",
    ),
    "start wrong count": (
        _set("start", "active_deg", [[0, 0]]),
        r"active_deg: expected \"straight\" or a list of 5",
    ),
    "start not a pair": (
        _set("start", "active_deg", [[0, 0, 0]] * 5),
        r"active_deg: expected a list of 2 numbers",
    ),
    "waypoints no points": (_waypoints(points=[], direction=[1, 0, 0]), r"points: expected a non-empty list"),
    "waypoints both directions": (
        _waypoints(points=[[0.1, 0.1, 1.0]], direction=[1, 0, 0], directions=[[1, 0, 0]]),
        r"give exactly one of `direction`",
    ),
    "waypoints direction count": (
        _waypoints(points=[[0.1, 0.1, 1.0], [0.1, 0.2, 1.0]], directions=[[1, 0, 0]]),
        r"directions: expected a list of 2 directions",
    ),
    "arc key in waypoints": (
        _waypoints(points=[[0.1, 0.1, 1.0]], direction=[1, 0, 0], nodes=3),
        r"task\.nodes: unknown key",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_problem_gives_a_clear_error(case, tmp_path):
    edit, pattern = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(toml_dumps(edited(edit)))
    with pytest.raises(eqplan.ProblemError, match=pattern) as info:
        eqplan.load_problem(path)
    assert str(path) in str(info.value)  # the message names the file


def test_not_toml(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("[arm\nsegments = ")
    with pytest.raises(eqplan.ProblemError, match="not valid TOML"):
        eqplan.load_problem(path)


@pytest.mark.parametrize("special", ["folder", "fifo", "device"])
def test_a_file_that_is_not_regular_is_refused_at_once(special, tmp_path):
    """A directory, a FIFO (opening it would wait for a writer) and /dev/zero (reading it never ends)."""
    path = {"folder": tmp_path, "fifo": tmp_path / "pipe.toml", "device": Path("/dev/zero")}[special]
    if special == "fifo":
        os.mkfifo(path)
    with pytest.raises(eqplan.ProblemError, match="not a regular file"):
        eqplan.load_problem(path)


def test_missing_file(tmp_path):
    with pytest.raises(eqplan.ProblemError, match="cannot read the file"):
        eqplan.load_problem(tmp_path / "nope.toml")


def test_writer_round_trips_the_paper_file():
    """The tests' TOML writer reproduces the paper's file exactly, so each edit is the only change."""
    assert tomllib.loads(toml_dumps(BASE)) == BASE


@pytest.mark.parametrize("case", ["zero segments", "radius parallel to normal", "start outside limits"])
def test_cli_exits_2_with_one_line_and_writes_nothing(case, tmp_path):
    edit, pattern = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(toml_dumps(edited(edit)))
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "eqplan", "solve", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert str(path) in lines[0]
    assert not out.exists()


def test_cli_exits_2_on_every_bad_kind(tmp_path):
    """Every kind of bad file above, through the CLI in one process (exit code 2, nothing written)."""
    from eqplan.cli import main

    for case in sorted(BAD):
        path = tmp_path / f"{case.replace(' ', '_')}.toml"
        path.write_text(toml_dumps(edited(BAD[case][0])))
        out = tmp_path / "out"
        assert main(["solve", str(path), "--out", str(out)]) == 2, case
        assert not out.exists(), case


def test_cli_bad_option(tmp_path):
    from eqplan.cli import main

    assert main(["solve", PAPER, "--out", str(tmp_path / "o"), "-o", "solver=nosuch"]) == 2
    assert main(["solve", PAPER, "--out", str(tmp_path / "o"), "-o", "bogus=1"]) == 2
    assert not (tmp_path / "o").exists()


def _key_paths(data, prefix=()):
    """Every key of a parsed TOML document, as a path (array entries by index)."""
    for k, v in data.items():
        yield (*prefix, k)
        if isinstance(v, dict):
            yield from _key_paths(v, (*prefix, k))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for i, entry in enumerate(v):
                yield from _key_paths(entry, (*prefix, k, i))


#: Values of a type no key of a problem file takes (a string is a name for some keys, a list a vector
#: for others, a table a table: only these three are wrong for every key that is a number or a name).
WRONG = [{"a": 1}, [["x"]], "not-a-value"]


@pytest.mark.parametrize("name", ["clutter_arc", "paper_arc_statics", "window"])
def test_every_key_refuses_a_wrong_type_naming_it(name):
    """Each key of a shipped problem given a table, a list of lists of strings or a stray string: a
    ProblemError whose key names it (its last part), never another exception."""
    data = tomllib.loads((ROOT / "problems" / f"{name}.toml").read_text())
    checked = 0
    for path in _key_paths(data):
        for wrong in WRONG:
            d = copy.deepcopy(data)
            t = d
            for k in path[:-1]:
                t = t[k]
            original = t[path[-1]]
            table = isinstance(original, dict)
            if table or (isinstance(original, list) and original and isinstance(original[0], dict)):
                continue  # a whole table: refused as the table (the cases above)
            t[path[-1]] = wrong
            with pytest.raises(eqplan.ProblemError) as info:
                problem_from_dict(d, path="p.toml")
            assert str(path[-1]) in info.value.key, (path, wrong, str(info.value))
            checked += 1
    assert checked > 30  # the walk reached the keys
