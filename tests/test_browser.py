"""``eqplan view``'s page in a real browser: Debian's Chromium driven by Playwright (marker ``browser``).

Run with ``python -m pytest -m browser`` after ``apt-get install chromium``;
the README's test command deselects these tests (``-m "not browser"`` in
pyproject's addopts).  A missing Chromium or Playwright fails them with one
line: they never skip.

What is asserted, on a cluttered qp plan (the packaged clutter arc):

* the page, opened from a file, makes no request but for itself (no http,
  https or websocket);
* at two times of the motion (set with the page's own time input), the
  canvas shows obstacle-red pixels where a pinhole camera of the page's pose
  (:func:`eqplan.view.page_camera`, field of view :data:`eqplan.view.FOV`)
  projects the spheres' centres, and arm-coloured pixels where it projects
  the links of the configuration recorded at that time;
* the two pictures differ where the arm is.

Pixel tolerances: a link 1.5 cm thick on a 3 m arm is 2-4 pixels wide at
this camera distance, so a projected link midpoint must have an arm pixel
within 4 pixels; links hidden behind a sphere are allowed for by asking it
of 80 % of them.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import eqplan
from eqplan.result_folder import read_result_folder
from eqplan.results import write_results

from .conftest import ROOT

pytestmark = pytest.mark.browser
CLUTTER = ROOT / "problems" / "clutter_arc.toml"
VIEWPORT = {"width": 960, "height": 640}
LOCAL_SCHEMES = ("file:", "data:", "blob:", "about:")


@pytest.fixture(scope="module")
def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail("Chromium not found: install Debian's package (apt-get install chromium)", pytrace=False)
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.fail("Playwright not installed: pip install '.[test]'", pytrace=False)
    return path


@pytest.fixture(scope="module")
def page_file(tmp_path_factory):
    """A cluttered qp plan written like ``eqplan solve`` writes it, and its page."""
    from eqplan.cli import main

    out = tmp_path_factory.mktemp("clutter") / "qp"
    write_results(eqplan.solve(eqplan.load_problem(CLUTTER), "qp"), out)
    assert main(["view", str(out), "-o", str(out / "view.html")]) == 0
    return out


def _is_obstacle(px: np.ndarray) -> np.ndarray:
    r, g, b = (px[..., i].astype(int) for i in range(3))
    return (r > 90) & (r > 1.8 * g) & (r > 1.8 * b)


def _is_arm(px: np.ndarray) -> np.ndarray:
    r, g, b = (px[..., i].astype(int) for i in range(3))
    blue = (b > r + 50) & (b > g + 25)
    yellow = (r > 150) & (g > 130) & (b < 100)
    magenta = (r > 150) & (b > 150) & (g < 100)
    return blue | yellow | magenta


def _project(points: np.ndarray, position, look_at, width: float, height: float) -> np.ndarray:
    """(k, 2) pixel coordinates of points (k, 3) [m] under a pinhole camera with up +z (OpenGL's)."""
    from eqplan.view import FOV

    f = np.asarray(look_at) - np.asarray(position)
    f /= np.linalg.norm(f)
    s = np.cross(f, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    d = np.asarray(points) - position
    x, y, z = d @ s, d @ u, d @ f
    t = math.tan(FOV / 2)
    return np.column_stack([width / 2 * (1 + x / (z * t * width / height)), height / 2 * (1 - y / (z * t))])


def _near(mask: np.ndarray, uv: np.ndarray, reach: int) -> np.ndarray:
    """(k,) whether ``mask`` is true within ``reach`` pixels of each pixel coordinate."""
    out = []
    for u, v in np.round(uv).astype(int):
        win = mask[max(v - reach, 0) : v + reach + 1, max(u - reach, 0) : u + reach + 1]
        out.append(bool(win.any()))
    return np.array(out)


def _screenshot_at(page, t: float, path: Path) -> np.ndarray:
    from PIL import Image

    box = page.locator("input.mantine-NumberInput-input")
    box.fill(f"{t:.3f}")
    box.press("Enter")
    page.wait_for_timeout(1500)
    page.locator("canvas").first.screenshot(path=str(path))
    return np.asarray(Image.open(path).convert("RGB"))


def test_the_page_draws_the_plan_offline(chromium, page_file, tmp_path):
    from playwright.sync_api import sync_playwright

    from eqplan.scene import joint_centres
    from eqplan.view import frames_of, page_camera

    result = read_result_folder(page_file)
    times, _, active = frames_of(result)
    position, look_at = page_camera(result)
    spheres = np.array([ob.center for ob in result.problem.scene.obstacles])
    requests, sockets = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=chromium,
            args=["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--no-first-run"],
        )
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.on("request", lambda r: requests.append(r.url))
            page.on("websocket", lambda w: sockets.append(w.url))
            page.goto((page_file / "view.html").as_uri())
            page.wait_for_selector("input.mantine-NumberInput-input", timeout=30_000)
            page.wait_for_timeout(1000)
            for close in page.locator("button.mantine-Notification-closeButton").all():
                close.click()  # the note that WebGL runs in software would cover the picture
            page.locator("button.mantine-ActionIcon-root").first.click()  # pause
            canvas = page.locator("canvas").first.bounding_box()
            shots = {}
            for k in (10, int(0.8 * len(times))):  # early in the approach, late in the task
                shots[k] = _screenshot_at(page, times[k] + 0.02, tmp_path / f"frame_{k}.png")  # 0.02 s < a frame
        finally:
            browser.close()
    foreign = [u for u in requests if not u.startswith(LOCAL_SCHEMES)]
    assert foreign == [] and sockets == [], (foreign, sockets)
    assert requests == [(page_file / "view.html").as_uri()]

    w, h = canvas["width"], canvas["height"]
    for k, img in shots.items():
        assert abs(img.shape[0] - h) <= 1 and abs(img.shape[1] - w) <= 1, (img.shape, w, h)  # whole pixels
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # not blank
        uv = _project(spheres, position, look_at, w, h)
        assert _near(_is_obstacle(img), uv, 2).all(), (k, uv)
        c = joint_centres(result.problem.arm, active[k])
        mids = _project(0.5 * (c[:-1] + c[1:]), position, look_at, w, h)
        seen = _near(_is_arm(img), mids, 4)
        assert seen.mean() >= 0.8, (k, seen)
    a, b = (_is_arm(shots[k]) for k in shots)
    assert (a ^ b).sum() > 200  # the arm moved: hundreds of its pixels differ
    keep = os.environ.get("EQPLAN_SCREENSHOT")
    if keep:  # the README's picture: EQPLAN_SCREENSHOT=results/clutter_arc/view.png python -m pytest -m browser
        shutil.copyfile(tmp_path / f"frame_{max(shots)}.png", keep)
