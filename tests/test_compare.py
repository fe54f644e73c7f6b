"""The comparison: its numbers are each planner's own, and the committed ones are current."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eqplan.cli import main
from eqplan.compare import COLUMNS, comparison_rows, format_cell, markdown_table, run_all

from .conftest import make_problem, write_waypoints

ROOT = Path(__file__).resolve().parent.parent


def small_problem():
    arm = make_problem(3, 3).arm
    frames = arm.fk_chain(np.radians([[[4.0, -2.0], [3.0, 5.0], [-6.0, 2.0]], [[5.0, -1.0], [2.0, 6.0], [-5.0, 3.0]]]))
    task = {
        "kind": "waypoints",
        "points": frames[:, :3, 3].tolist(),
        "directions": frames[:, :3, 2].tolist(),
        "node_time": 0.1,
    }
    return make_problem(3, 3, task=task)


def test_comparison_numbers_are_each_planners_summary():
    trajs = run_all(small_problem())
    rows = comparison_rows(trajs)
    assert [r["planner"] for r in rows] == ["rr", "qp", "nlp"]
    for t, r in zip(trajs, rows, strict=True):
        for key, _, _ in COLUMNS:
            assert r[key] == t.summary.get(key), key  # absent (no scene): None, shown as "-"
        # and the summary's figures are those of the measured errors
        assert r["max_pos_err_m"] == t.measured.pos_err_m.max()
        assert r["median_dir_err_deg"] == np.median(t.measured.dir_err_deg)
        steps = np.degrees(np.abs(np.diff(t.active, axis=0))).max()
        assert r["max_joint_step_deg"] == pytest.approx(steps, rel=1e-15)


def test_compare_in_clutter_shows_the_blind_plan_colliding(tmp_path):
    """With a scene, compare adds qp blind to it: negative clearance, status collision; qp and nlp with
    the scene keep the margin (measured on the chain).  Exit 1 only for the runs with the scene."""
    text = (ROOT / "problems" / "clutter_arc.toml").read_text().replace("nodes = 101", "nodes = 41")
    (tmp_path / "c.toml").write_text(text)
    code = main(["compare", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out"), "--no-plots"])
    rows = {r["planner"]: r for r in json.loads((tmp_path / "out" / "comparison.json").read_text())["planners"]}
    assert list(rows) == ["rr", "qp-blind", "qp", "nlp"]
    assert rows["qp-blind"]["status"] == "collision" and rows["qp-blind"]["min_clearance_m"] < 0
    for name in ("qp", "nlp"):
        assert rows[name]["min_clearance_m"] >= 0.01 and rows[name]["status"] in ("ok", "too_fast")
    assert code == (0 if all(rows[n]["status"] == "ok" for n in ("rr", "qp", "nlp")) else 1)
    summary = json.loads((tmp_path / "out" / "qp-blind" / "summary.json").read_text())
    assert summary["planner"] == "qp" and summary["options"]["scene"] is False


def test_cli_compare_writes_everything(tmp_path):
    p = small_problem()
    # 1 s between the two nodes: slow enough for the default rate limits (0.1 s is too fast)
    path = write_waypoints(tmp_path / "small.toml", 3, 3, p.targets.positions, p.targets.directions, node_time=1.0)
    out = tmp_path / "cmp"
    code = main(["compare", str(path), "--out", str(out)])
    assert code == 0  # with 1 s per node even rr's fixed gain reaches the node (with 0.1 s it ends 1.8 mm short)
    names = {f.name for f in out.iterdir()}
    assert {"comparison.json", "comparison.md", "errors.png", "configurations.png", "joints.png", "motion.png"} <= names
    for planner in ("rr", "qp", "nlp"):
        summary = json.loads((out / planner / "summary.json").read_text())
        assert (out / planner / "motion.csv").is_file()
        row = next(r for r in json.loads((out / "comparison.json").read_text())["planners"] if r["planner"] == planner)
        assert row["max_pos_err_m"] == summary["max_pos_err_m"]
        assert row["status"] == summary["status"]
        assert summary["status"] == "ok"
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_format_cell():
    assert format_cell(6.1e-14, "error", 1e-12) == "< 1e-13"
    assert format_cell(1.34e-6, "error", 1e-5) == "1.34e-06"
    assert format_cell(0.0, "violation") == "0"
    assert format_cell(3e-15, "violation") == "< 1e-09"
    assert format_cell(6.0826, "violation") == "6.08"


def _cells(markdown: str) -> list[list[str]]:
    lines = [line for line in markdown.splitlines() if line.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    timed = {h for _, h, kind in COLUMNS if kind == "time"}
    skip = {i for i, h in enumerate(head) if h in timed}
    return [[c.strip() for i, c in enumerate(r.strip("|").split("|")) if i not in skip] for r in lines[2:]]


def test_committed_paper_table_is_current(paper):
    """results/paper_arc/comparison.md and the README's table come from the current code (timings aside)."""
    fresh = markdown_table(comparison_rows(run_all(paper)))
    committed = (ROOT / "results" / "paper_arc" / "comparison.md").read_text()
    assert _cells(committed) == _cells(fresh)
    readme = (ROOT / "README.md").read_text()
    block = readme.split("<!-- comparison:start -->", 1)[1].split("<!-- comparison:end -->", 1)[0]
    assert _cells(block) == _cells(fresh)
