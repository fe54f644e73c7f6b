"""Figures of trajectories (matplotlib; imported only when a plot is asked for).

* :func:`errors_figure`: position and direction error per node, log scale,
  with the paper's reported bounds (the paper's Fig. 6);
* :func:`configurations_figure`: the arm in 3D at several nodes, the targets
  and their directions (the paper's Fig. 7), equal axis scales;
* :func:`joints_figure`: every active angle over time, with the box;
* :func:`motion_figure`: the timed motion: angles, rates and (with cables)
  cable displacements and speeds against time, limits drawn, the approach
  shaded.

Each returns a matplotlib Figure; :func:`png_bytes` renders one.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .obstacles import kind_of  # noqa: E402
from .planners.base import Trajectory  # noqa: E402

PAPER_POS_BOUND_M = 1e-5  # the paper: position error under 0.01 mm at every node
PAPER_DIR_BOUND_DEG = 1e-3  # and direction error under 0.001 deg
FLOOR = 1e-17  # exact zeros drawn here on the log scale
COLORS = {"rr": "tab:red", "qp": "tab:blue", "nlp": "tab:green"}


def _color(name: str, k: int):
    return COLORS.get(name, f"C{k + 3}")


def errors_figure(trajs: Sequence[Trajectory]):
    fig, (ax_p, ax_d) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, constrained_layout=True)
    for k, t in enumerate(trajs):
        time = t.problem.targets.times
        ax_p.semilogy(
            time, np.maximum(t.measured.pos_err_m, FLOOR), ".-", ms=3, lw=1, color=_color(t.name, k), label=t.name
        )
        ax_d.semilogy(
            time,
            np.maximum(t.measured.dir_err_deg, FLOOR),
            ".-",
            ms=3,
            lw=1,
            color=_color(t.name, k),
            label=t.name,
        )
    ax_p.axhline(PAPER_POS_BOUND_M, color="k", ls="--", lw=1, label="paper's bound (0.01 mm)")
    ax_d.axhline(PAPER_DIR_BOUND_DEG, color="k", ls="--", lw=1, label="paper's bound (0.001 deg)")
    ax_p.set_ylabel("position error |p_t - p_e| [m]")
    ax_d.set_ylabel("direction error phi [deg]")
    ax_d.set_xlabel("time [s]")
    name = trajs[0].problem.name if trajs else ""
    ax_p.set_title(f"{name}: tracking errors per node, measured on the {trajs[0].problem.arm.axes}-axis chain")
    for ax in (ax_p, ax_d):
        ax.grid(True, which="major", alpha=0.4)
        ax.legend(loc="best", fontsize=8)
    return fig


def _chain_points(arm, active) -> np.ndarray:
    """(Nn + 1, 3): the base, then every link's end on the real chain, for active angles (N, 2) [rad]."""
    frames = arm.chain_frames(active)
    return np.array([np.zeros(3)] + [f[:3, 3] for kind, _, _, f in frames if kind == "link"])


def _equal_axes_3d(ax, points: np.ndarray) -> None:
    """Cube limits around ``points`` (k, 3) so that the three axes share one scale [m]; labels."""
    centre = 0.5 * (points.max(axis=0) + points.min(axis=0))
    half = 0.5 * (points.max(axis=0) - points.min(axis=0)).max() * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def draw_obstacles(ax, scene) -> list[np.ndarray]:
    """Draw a scene's obstacles on a 3D axis, each as its kind draws it (:mod:`eqplan.obstacles`: spheres
    and capsules as surfaces, boxes as edges, halfspaces as a patch of their plane); returns points that
    bound them (for equal axes)."""
    if scene is None:
        return []
    pts = []
    for ob in scene.obstacles:
        pts.extend(kind_of(ob).draw(ax, ob))
    return pts


def configurations_figure(traj: Trajectory, count: int = 6):
    tg = traj.problem.targets
    nodes = np.unique(np.linspace(0, tg.nodes - 1, min(count, tg.nodes)).round().astype(int))
    fig = plt.figure(figsize=(8, 8), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    cmap = plt.get_cmap("viridis")
    every = []
    for i, k in enumerate(nodes):
        pts = _chain_points(traj.problem.arm, traj.active[k])
        every.append(pts)
        c = cmap(i / max(1, len(nodes) - 1))
        ax.plot(*pts.T, "-", color=c, lw=2, label=f"node {k} (t = {tg.times[k]:g} s)")
        seg_ends = pts[:: traj.problem.arm.joints_per_segment]
        ax.plot(*seg_ends.T, "o", color=c, ms=3)
    ax.plot(*tg.positions.T, "k-", lw=1.5, label="target path")
    scale = 0.15 * traj.problem.arm.length
    sel = tg.positions[nodes]
    ax.quiver(*sel.T, *(tg.directions[nodes] * scale).T, color="tab:red", lw=1.5, label="target direction a_t")
    ax.plot([0], [0], [0], "ks", ms=6, label="base")
    obstacles = draw_obstacles(ax, traj.problem.scene)
    _equal_axes_3d(ax, np.vstack(every + [tg.positions] + ([np.array(obstacles)] if obstacles else [])))
    ax.set_title(f"{traj.problem.name}: configurations along the path ({traj.planner})")
    ax.legend(loc="upper left", fontsize=8)
    ax.view_init(elev=20, azim=-60)
    return fig


def joints_figure(trajs: Sequence[Trajectory]):
    n = trajs[0].problem.arm.segments
    fig, axes = plt.subplots(
        len(trajs), 1, figsize=(8, 2.6 * len(trajs) + 0.6), sharex=True, squeeze=False, constrained_layout=True
    )
    lim = np.degrees(trajs[0].problem.arm.joint_limit)
    for ax, t in zip(axes[:, 0], trajs, strict=True):
        time = t.problem.targets.times
        deg = np.degrees(t.active)
        for i in range(n):
            c = plt.get_cmap("tab20")(2 * (i % 10) / 20) if n > 1 else "C0"
            ax.plot(time, deg[:, i, 0], "-", color=c, lw=1.2, label=f"pitch_{i + 1}")
            ax.plot(time, deg[:, i, 1], "--", color=c, lw=1.2, label=f"yaw_{i + 1}")
        ax.axhspan(lim, max(lim, deg.max()) + 1, color="0.5", alpha=0.2)
        ax.axhspan(min(-lim, deg.min()) - 1, -lim, color="0.5", alpha=0.2, label="outside the box")
        ax.axhline(lim, color="k", lw=1.2, label=f"box +/-{lim:g} deg")
        ax.axhline(-lim, color="k", lw=1.2)
        ax.set_ylabel("angle [deg]")
        ax.set_title(f"{t.name}: active angles (largest {np.abs(deg).max():.2f} deg)", fontsize=10)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    return fig


def motion_figure(traj: Trajectory):
    """The timed motion of ``traj`` (``traj.motion``) against time."""
    m = traj.motion
    arm = traj.problem.arm
    panels = 2 + (2 if m.cables is not None else 0) + (1 if m.clearance_m is not None else 0)
    panels += 1 if m.tensions is not None else 0
    fig, axes = plt.subplots(panels, 1, figsize=(8, 2.3 * panels + 0.6), sharex=True, constrained_layout=True)
    t = m.t
    approach_end = float(t[m.node_rows[0]])
    lim = np.degrees(arm.joint_limit)
    vmax = np.degrees(m.settings.max_velocity)
    n = arm.segments

    def angles(ax, values, label, bound, unit):
        for i in range(n):
            c = plt.get_cmap("tab20")(2 * (i % 10) / 20) if n > 1 else "C0"
            ax.plot(t, values[:, i, 0], "-", color=c, lw=1.1, label=f"pitch_{i + 1}")
            ax.plot(t, values[:, i, 1], "--", color=c, lw=1.1, label=f"yaw_{i + 1}")
        ax.axhline(bound, color="k", lw=1.1, label=f"limit +/-{bound:g} {unit}")
        ax.axhline(-bound, color="k", lw=1.1)
        ax.set_ylabel(label)

    angles(axes[0], np.degrees(m.active), "angle [deg]", lim, "deg")
    angles(axes[1], np.degrees(m.rates), "rate [deg/s]", vmax, "deg/s")
    axes[0].plot(t[m.node_rows], np.degrees(m.active[m.node_rows, 0, 0]), "k.", ms=2, label="nodes (pitch_1)")
    if m.cables is not None:
        axes[2].plot(t, m.cables * 1e3, lw=1)
        axes[2].set_ylabel("cable displacement [mm]")
        axes[3].plot(t, m.cable_rates * 1e3, lw=1)
        axes[3].set_ylabel("cable speed [mm/s]")
        if m.cable_speed_limit is not None:
            for sign in (1, -1):
                axes[3].axhline(sign * m.cable_speed_limit * 1e3, color="k", lw=1.1)
    if m.tensions is not None:  # after the cable panels: the tensions that hold each sample
        ax = axes[4]
        ax.plot(t, m.tensions, lw=1)
        cab = traj.problem.cables
        ax.axhline(cab.min_tension, color="k", lw=1.1, ls=":", label=f"min_tension {cab.min_tension:g} N")
        if cab.max_tension is not None:
            ax.axhline(cab.max_tension, color="k", lw=1.1, label=f"max_tension {cab.max_tension:g} N")
        ax.set_ylabel("tension [N]")
        ax.legend(loc="upper right", fontsize=7)
    if m.clearance_m is not None:
        ax = axes[-1]
        ax.plot(t, m.clearance_m * 1e3, "-", color="tab:purple", lw=1.2, label="clearance (chain)")
        ax.axhline(traj.problem.scene.margin * 1e3, color="k", lw=1.1, ls="--", label="margin")
        ax.set_ylabel("clearance [mm]")
        ax.legend(loc="upper right", fontsize=7)
    for ax in axes:
        ax.axvspan(0, approach_end, color="tab:orange", alpha=0.12, lw=0)
        ax.grid(True, alpha=0.3)
    axes[0].text(approach_end / 2, lim * 0.9, "approach", ha="center", va="top", fontsize=8)
    axes[0].legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7)
    axes[-1].set_xlabel("time [s]")
    info = m.info
    axes[0].set_title(
        f"{traj.problem.name} ({traj.planner}): {info['timing']} timing, {m.duration:.2f} s, "
        f"approach {info['approach_duration_s']:.2f} s"
        + (f", slowed by {m.slowdown:.3g} (too fast)" if m.status == "too_fast" else ""),
        fontsize=10,
    )
    return fig


def workspace_figure(wmap, title: str = ""):
    """Slices through the base axis (x-z at y = 0, y-z at x = 0) coloured by the fraction of the
    map's directions reached, and a 3D view of the points reached."""
    frac = wmap.per_point.mean(axis=1)
    pts = wmap.points[:: len(wmap.spec.directions)]
    step = wmap.spec.step
    fig = plt.figure(figsize=(13, 4.6), constrained_layout=True)
    reach = wmap.spec.build_arm().length
    for col, (axis, other, name) in enumerate(((1, 0, "y"), (0, 1, "x"))):
        ax = fig.add_subplot(1, 3, col + 1)
        on = np.abs(pts[:, axis]) < step / 2
        sc = ax.scatter(
            pts[on, other],
            pts[on, 2],
            c=frac[on],
            cmap="viridis",
            vmin=0,
            vmax=1,
            marker="s",
            s=max(4.0, 9000 * step**2 / reach**2),
        )
        ax.add_patch(plt.Circle((0, 0), reach, fill=False, color="0.5", lw=0.8, ls="--"))
        ax.plot([0], [0], "ks", ms=5)
        ax.set_aspect("equal")
        ax.set_xlabel(f"{'xy'[other]} [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"slice {name} = 0: fraction of directions reached", fontsize=9)
    fig.colorbar(sc, ax=fig.axes[:2], shrink=0.8, label="directions reached")
    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    some = frac > 0
    ax3.scatter(*pts[some].T, c=frac[some], cmap="viridis", vmin=0, vmax=1, s=4, alpha=0.5)
    _equal_axes_3d(ax3, np.vstack([pts, [[0, 0, 0]]]))
    ax3.set_title("points reached (some direction)", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return fig


def png_bytes(fig, dpi: int = 110) -> bytes:
    """The figure as PNG bytes (and the figure closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def animation_gif(
    problem,
    active: np.ndarray,
    path,
    fps: float | None = None,
    on_frame=None,
    dpi: int = 80,
    times: np.ndarray | None = None,
    phases: np.ndarray | None = None,
) -> None:
    """Write a GIF of the arm following ``active`` (frames, N, 2) [rad] to ``path``.

    times, phases: the time [s] and phase of each frame (a motion's samples);
    default: the nodes at their task times.  fps: frames per second
    (default: real time); on_frame(k, total): called after each rendered
    frame (progress).
    """
    from matplotlib.animation import PillowWriter

    arm, tg = problem.arm, problem.targets
    pts = np.array([_chain_points(arm, a) for a in active])
    tips = pts[:, -1]
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*tg.positions.T, "k-", lw=1, label="target path")
    (arm_line,) = ax.plot([], [], [], "-", color="tab:blue", lw=2.5, label="arm (2Nn-axis chain)")
    (seg_pts,) = ax.plot([], [], [], "o", color="tab:blue", ms=3)
    (tip_line,) = ax.plot([], [], [], "-", color="tab:orange", lw=1.5, label="tip path")
    ax.plot([0], [0], [0], "ks", ms=5)
    obstacles = draw_obstacles(ax, problem.scene)
    _equal_axes_3d(ax, np.vstack([pts.reshape(-1, 3), tg.positions] + ([np.array(obstacles)] if obstacles else [])))
    ax.legend(loc="upper left", fontsize=8)
    ax.view_init(elev=20, azim=-60)
    title = ax.set_title("")

    def draw(k):
        arm_line.set_data_3d(*pts[k].T)
        seg = pts[k][:: arm.joints_per_segment]
        seg_pts.set_data_3d(*seg.T)
        tip_line.set_data_3d(*tips[: k + 1].T)
        if times is None:
            title.set_text(f"{problem.name}: node {k} / {len(active) - 1}, t = {tg.times[k]:.2f} s")
        else:
            title.set_text(f"{problem.name}: {phases[k]}, t = {times[k]:.2f} s")

    if times is None:
        rate = fps if fps is not None else 1.0 / problem.node_time
    else:
        rate = fps if fps is not None else 1.0 / max(float(np.median(np.diff(times))), 1e-3)
    # the writer driven directly: FuncAnimation.save draws each frame twice (its draw_idle, then the grab)
    writer = PillowWriter(fps=rate)
    try:
        with writer.saving(fig, str(path), dpi):
            for k in range(len(active)):
                draw(k)
                writer.grab_frame()
                if on_frame:
                    on_frame(k + 1, len(active))
    finally:
        plt.close(fig)
