"""A plan in the browser (ARM.md section 11): one self-contained HTML page made with viser.

:func:`view_page` records a viser scene of a result folder and embeds it in
viser's own client page (one HTML file of about 0.9 MB that makes no network
request): the obstacles, the target path with its directions and nodes, the
tip's path, and the arm's body as link capsules moving through the motion of
``motion.csv`` (approach and task) at real time, with viser's play/pause
button and time slider.  Where the problem has a scene each link is coloured
by its own clearance (:data:`CLEARANCE_COLORS`); a label shows the time and
the phase.

Why viser: it is a maintained 3D viewer for robotics whose recorded scenes
play back offline with a timeline, so eqplan writes the scene, not a viewer.

Colours (chosen so that a test can tell the parts of the picture apart by
hue): obstacles :data:`OBSTACLE_COLOR` (red), targets green, the arm blue
far from contact, yellow at the margin, magenta below it.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math

import numpy as np

from .obstacles import kind_of
from .result_folder import ResultFolder

log = logging.getLogger(__name__)

#: Frames per second of the recorded motion (the page plays it at real time).
FPS = 20.0
#: Most frames a page holds; a longer motion is recorded at a lower rate.
MAX_FRAMES = 600
#: Bytes of link poses a page holds at most (each frame: 7 float32 per link): with viser's client of
#: about 0.82 MB, base64 and compression, pages stay under 2 MB for arms of any size.
FRAME_BYTES = 700_000
OBSTACLE_COLOR = (215, 70, 55)
TARGET_COLOR = (30, 160, 60)
TIP_PATH_COLOR = (110, 110, 110)
ARM_COLOR = (50, 115, 230)
#: The arm's colours by clearance: far (at least :data:`FAR` above the margin), at the margin, below it.
CLEARANCE_COLORS = {"far": ARM_COLOR, "margin": (240, 200, 30), "below": (225, 40, 210)}
#: Clearance above the margin [m] from which a link is drawn in the far colour.
FAR = 0.05
#: The camera's vertical field of view [rad].
FOV = math.radians(50.0)
#: Direction from the scene's centre to the camera (normalised), and the up direction.
VIEW_DIRECTION = np.array([1.0, -1.6, 0.8]) / np.linalg.norm([1.0, -1.6, 0.8])
UP = (0.0, 0.0, 1.0)


# ------------------------------------------------------------------ meshes
def cylinder_mesh(sides: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A unit cylinder (radius 1, from z = -0.5 to 0.5) with caps: vertices (V, 3), faces (F, 3)."""
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.column_stack([np.cos(ang), np.sin(ang)])
    verts = np.vstack([np.column_stack([ring, np.full(sides, -0.5)]), np.column_stack([ring, np.full(sides, 0.5)])])
    verts = np.vstack([verts, [[0, 0, -0.5], [0, 0, 0.5]]])
    faces = []
    for i in range(sides):
        j = (i + 1) % sides
        faces += [[i, j, sides + j], [i, sides + j, sides + i]]
        faces += [[2 * sides, j, i], [2 * sides + 1, sides + i, sides + j]]
    return verts, np.array(faces)


def _sphere_mesh(rings: int = 8, sides: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A unit UV sphere: vertices (V, 3), faces (F, 3)."""
    theta = np.pi * np.arange(1, rings) / rings
    phi = 2 * np.pi * np.arange(sides) / sides
    t, p = np.meshgrid(theta, phi, indexing="ij")
    body = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    verts = np.vstack([[[0, 0, 1.0]], body, [[0, 0, -1.0]]])
    faces, last = [], len(verts) - 1
    for j in range(sides):
        k = (j + 1) % sides
        faces.append([0, 1 + j, 1 + k])
        faces.append([last, 1 + (rings - 2) * sides + k, 1 + (rings - 2) * sides + j])
    for i in range(rings - 2):
        for j in range(sides):
            k = (j + 1) % sides
            a, b, c, d = 1 + i * sides + j, 1 + i * sides + k, 1 + (i + 1) * sides + j, 1 + (i + 1) * sides + k
            faces += [[a, c, d], [a, d, b]]
    return verts, np.array(faces)


def capsule_mesh(length: float, radius: float, rings: int = 4, sides: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A capsule from the origin to ``(0, 0, length)`` of ``radius`` [m]: vertices (V, 3), faces (F, 3)."""
    verts, faces = _sphere_mesh(2 * rings + 1, sides)  # no ring on the equator: the halves part there
    verts = verts * radius
    verts[verts[:, 2] > 1e-12 * radius, 2] += length  # the upper half moves to the far end
    return verts, faces


def z_to(directions: np.ndarray) -> np.ndarray:
    """(k, 4) unit quaternions ``(w, x, y, z)`` turning +z onto each unit direction (k, 3)."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    q = np.column_stack([1.0 + d[:, 2], -d[:, 1], d[:, 0], np.zeros(len(d))])
    flip = q[:, 0] < 1e-9  # pointing down -z: half a turn about x
    q[flip] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def matrix_quaternion(rot) -> np.ndarray:
    """(4,) the unit quaternion ``(w, x, y, z)`` of a rotation matrix (3, 3)."""
    m = np.asarray(rot, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0] * 4
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i], q[1 + j], q[1 + k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def clearance_colors(clear: np.ndarray, margin: float) -> np.ndarray:
    """(L, 3) uint8 colours of links with clearances ``clear`` (L,) [m]: :data:`CLEARANCE_COLORS`, the far
    and margin colours blended linearly over ``[margin, margin + FAR]``."""
    far, at, below = (np.array(CLEARANCE_COLORS[k], dtype=float) for k in ("far", "margin", "below"))
    w = np.clip((np.asarray(clear) - margin) / FAR, 0.0, 1.0)[:, None]
    out = at + w * (far - at)
    out[np.asarray(clear) < margin] = below
    return out.round().astype(np.uint8)


# ------------------------------------------------------------------ obstacles
def obstacle_points(ob) -> np.ndarray:
    """(k, 3) points [m] whose bounding box holds a bounded obstacle; a halfspace gives its plane's point
    nearest to the base origin (:meth:`eqplan.obstacles.ObstacleKind.points`)."""
    return kind_of(ob).points(ob)


# ------------------------------------------------------------------ the page
def frames_of(result: ResultFolder, fps: float = FPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recorded frames: times [s], phases and active angles (F, N, 2), from ``motion.csv`` at ``fps``
    (fewer where :data:`MAX_FRAMES` or :data:`FRAME_BYTES` caps them), or the nodes at their times when the
    folder has no motion."""
    m = result.motion
    if m is None:
        times = result.problem.targets.times - result.problem.targets.times[0]
        return times, np.full(len(times), "task"), result.active
    arm = result.problem.arm
    most = min(MAX_FRAMES, max(2, FRAME_BYTES // (28 * arm.segments * arm.joints_per_segment)))
    rate = min(fps, (most - 1) / m.t[-1]) if m.t[-1] > 0 else fps
    want = np.arange(0.0, m.t[-1] + 1e-9, 1.0 / rate)
    pick = np.unique(np.searchsorted(m.t, want).clip(0, len(m.t) - 1))
    if pick[-1] != len(m.t) - 1:
        pick = np.append(pick, len(m.t) - 1)  # the last row: at rest at the last node
    return m.t[pick], m.phase[pick], m.active[pick]


def camera_for(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, look-at) [m] of a camera that sees every point (k, 3) from :data:`VIEW_DIRECTION`."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.05)
    distance = 1.1 * radius / math.sin(0.5 * FOV)
    return centre + distance * VIEW_DIRECTION, centre


def page_camera(result: ResultFolder, fps: float = FPS) -> tuple[np.ndarray, np.ndarray]:
    """(position, look-at) [m] of the page's initial camera: it sees the body in every frame, the
    targets and the bounded obstacles (its field of view :data:`FOV`, up :data:`UP`)."""
    from .scene import joint_centres

    _, _, active = frames_of(result, fps)
    return _camera(result.problem, joint_centres(result.problem.arm, active))


def _camera(problem, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`page_camera` of the frames' joint centres (F, N n + 1, 3)."""
    points = [centres.reshape(-1, 3), problem.targets.positions]
    if problem.scene is not None:
        points += [obstacle_points(ob) for ob in problem.scene.obstacles]
    return camera_for(np.vstack(points))


def view_page(result: ResultFolder, fps: float = FPS) -> str:
    """The HTML text of one self-contained page showing ``result`` (see the module docstring)."""
    import viser

    from .scene import checks_anything, joint_centres, link_clearances

    problem = result.problem
    arm, scene = problem.arm, problem.scene
    times, phases, active = frames_of(result, fps)
    centres = joint_centres(arm, active)  # (F, N n + 1, 3), the equivalent arm's closed form (exact)
    tg = problem.targets
    radius = scene.link_radius if scene is not None and scene.link_radius > 0 else 0.006 * arm.length
    with_clearance = checks_anything(scene, arm)
    links = centres.shape[1] - 1

    def colours(k):
        """(L, 3) every link's colour in frame ``k``: by its clearance where the scene checks any."""
        if not with_clearance:
            return np.tile(np.array(ARM_COLOR, dtype=np.uint8), (links, 1))
        return clearance_colors(link_clearances(scene, centres[k]), scene.margin)

    quiet = io.StringIO()
    with contextlib.redirect_stdout(quiet), contextlib.redirect_stderr(quiet):  # viser's banner and notes
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        api = server.scene
        api.set_up_direction("+z")
        serializer = server.get_scene_serializer()
        api.add_grid("/grid", width=2 * arm.length, height=2 * arm.length, cell_size=0.1, position=(0, 0, 0))
        if scene is not None:
            for i, ob in enumerate(scene.obstacles):
                kind_of(ob).add_to(api, f"/obstacles/{i}", ob, arm.length, OBSTACLE_COLOR)
        # the target path, its directions and its nodes
        if tg.nodes > 1:
            seg = np.stack([tg.positions[:-1], tg.positions[1:]], axis=1)
            api.add_line_segments("/targets/path", seg, TARGET_COLOR, thickness=0.004 * arm.length)
        step = max(1, tg.nodes // 25)
        arrows = np.stack([tg.positions[::step], tg.positions[::step] + 0.05 * arm.length * tg.directions[::step]], 1)
        api.add_line_segments("/targets/directions", arrows, TARGET_COLOR, thickness=0.002 * arm.length)
        api.add_point_cloud(
            "/targets/nodes", tg.positions, colors=TARGET_COLOR, point_size=0.006 * arm.length, point_shape="circle"
        )
        tip = centres[:, -1]
        if len(tip) > 1:
            api.add_line_segments(
                "/motion/tip_path", np.stack([tip[:-1], tip[1:]], 1), TIP_PATH_COLOR, thickness=0.0015 * arm.length
            )
        pos, look = _camera(problem, centres)
        server.initial_camera.position = tuple(pos)
        server.initial_camera.look_at = tuple(look)
        server.initial_camera.up = UP
        server.initial_camera.fov = FOV

        # the body: one instanced capsule mesh per distinct link length, each instance a link
        lengths = np.repeat(arm.link_lengths, arm.joints_per_segment)
        groups = [np.flatnonzero(lengths == length) for length in np.unique(lengths)]
        handles = []
        first = colours(0)
        for g in groups:
            verts, faces = capsule_mesh(float(lengths[g[0]]), radius)
            starts, quat = _links(centres[0], g)
            handles.append(
                api.add_batched_meshes_simple(
                    f"/arm/links_{len(handles)}",
                    verts,
                    faces,
                    batched_wxyzs=quat,
                    batched_positions=starts,
                    batched_colors=first[g],
                    lod="off",
                )
            )
        label = api.add_label("/label", _label(times[0], phases[0]), position=(0.0, 0.0, 0.0))
        for k in range(1, len(times)):
            serializer.insert_sleep(float(times[k] - times[k - 1]))
            now = colours(k) if with_clearance else None
            for g, h in zip(groups, handles, strict=True):
                h.batched_positions, h.batched_wxyzs = _links(centres[k], g)
                if now is not None and not np.array_equal(now[g], h.batched_colors):
                    h.batched_colors = now[g]
            label.text = _label(times[k], phases[k])
        html = serializer.as_html()
    finally:
        with contextlib.redirect_stdout(quiet), contextlib.redirect_stderr(quiet):
            server.stop()
    log.info("view: %d frames over %.3g s, %d bytes", len(times), times[-1], len(html))
    return html


def _links(centres: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The links ``which`` of a body with joint centres (L + 1, 3): their start points (k, 3) and the
    quaternions turning +z onto them (k, 4)."""
    a, b = centres[which], centres[which + 1]
    return a, z_to((b - a) / np.linalg.norm(b - a, axis=1, keepdims=True))


def _label(t: float, phase: str) -> str:
    return f"t = {t:.2f} s ({phase})"
