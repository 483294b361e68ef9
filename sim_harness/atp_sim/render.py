"""Pictures of a plan or an executed motion, as in the paper's figures: the arm drawn as its chain of
joint origins at several instants (fading from start to end), the end-effector path, the goal, and
the table with the objects' stand-ins. The views come from the motion itself (atp.robot.views): the
plane in which the hand moves most, equal aspect, limits from the motion and the arm's reach, so that
any arm, facing any way, is drawn whole and at its own scale. Matplotlib's Agg canvas: headless, no
PyBullet needed.

Shapes: positions (T, D) rad; executed (N, D) rad; goal (3,) m.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.ticker import MaxNLocator

from atp.errors import InvalidArgumentError
from atp.robot.kinematics import ROBOT_NAMES, Robot
from atp.robot.views import axis_label, plane_title, robot_view
from atp_sim.trajectory import parse_trajectory
from atp.robot.urdf import rpy_matrix
from atp_sim.world import PAPER_OBJECTS

NUM_POSES = 6
DPI = 100
OBJECT_LINE_COLOURS = {"table": "#9a7250", "bottle": "#3399e6", "bag": "#cc4c4c"}


def arm_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """q (N, D) rad -> (N, D + 2, 3) m: the base origin, each joint's origin, the end effector."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    pose, origins, _ = robot.chain.frames(q)
    base = np.zeros((q.shape[0], 1, 3))
    return np.concatenate([base, origins, pose[:, None, :3, 3]], axis=1)


def obstacle_lines(o) -> list[np.ndarray]:
    """Wireframe polylines (each (n, 3) m) of an obstacle (atp.plan.obstacles.Obstacle): a box's 12 edges, a
    cylinder's end rings and four sides, a sphere's three great circles."""
    rot = rpy_matrix(np.asarray(o.rpy, dtype=np.float64)) if o.rpy is not None else np.eye(3)
    c = np.asarray(o.center, dtype=np.float64)
    ang = np.linspace(0, 2 * np.pi, 40)
    lines = []
    if o.shape == "box":
        h = np.asarray(o.half_extents)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        for i in range(8):
            for j in range(i + 1, 8):
                if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                    lines.append(corners[[i, j]])
    elif o.shape == "cylinder":
        r, hh = o.radius, o.height / 2
        for dz in (-hh, hh):
            lines.append(np.stack([r * np.cos(ang), r * np.sin(ang), np.full_like(ang, dz)], 1))
        for a in (0.0, np.pi / 2, np.pi, 1.5 * np.pi):
            lines.append(np.array([[r * np.cos(a), r * np.sin(a), z] for z in (-hh, hh)]))
    else:
        r, z = o.radius, np.zeros_like(ang)
        cs, sn = r * np.cos(ang), r * np.sin(ang)
        lines += [np.stack([cs, sn, z], 1), np.stack([cs, z, sn], 1), np.stack([z, cs, sn], 1)]
    return [pts @ rot.T + c for pts in lines]


def _colour(o) -> str:
    return OBJECT_LINE_COLOURS.get(o.name, "#555566")


def clip_polyline(pts: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The parts of a polyline (n, 3) m inside an axis-aligned box (3, 2) [[lo, hi] per axis]: (m, 3),
    each segment cut to the box (Liang-Barsky), rows of NaN between pieces (matplotlib's 3-D axes do
    not clip what is drawn beyond their limits; 2-D axes do)."""
    a, b = pts[:-1], pts[1:]
    d = b - a
    t0, t1 = np.zeros(len(a)), np.ones(len(a))
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            lo_t, hi_t = (box[k, 0] - a[:, k]) / d[:, k], (box[k, 1] - a[:, k]) / d[:, k]
            still = d[:, k] == 0.0
            inside = (a[:, k] >= box[k, 0]) & (a[:, k] <= box[k, 1])
            t0 = np.where(still, np.where(inside, t0, 1.0), np.maximum(t0, np.minimum(lo_t, hi_t)))
            t1 = np.where(still, np.where(inside, t1, 0.0), np.minimum(t1, np.maximum(lo_t, hi_t)))
    keep = t0 < t1
    if not keep.any():
        return np.zeros((0, 3))
    pieces = np.stack([a + t0[:, None] * d, a + t1[:, None] * d, np.full_like(a, np.nan)], axis=1)[keep]
    return pieces.reshape(-1, 3)


def _scene(ax, plane: tuple[int, int] | None, obstacles, box: np.ndarray | None = None) -> None:
    """Obstacle outlines; plane (i, j) projects onto those axes, None draws in 3-D, cut to box (3, 2) m
    when given."""
    for o in obstacles:
        for e in obstacle_lines(o):
            if plane is None:
                e = e if box is None else clip_polyline(e, box)
                if len(e):
                    ax.plot(e[:, 0], e[:, 1], e[:, 2], color=_colour(o), lw=0.8)
            else:
                ax.plot(e[:, plane[0]], e[:, plane[1]], color=_colour(o), lw=0.8)


def render_motion(robot: Robot, positions: np.ndarray, goal=None, executed: np.ndarray | None = None,
                  title: str | None = None, num_poses: int = NUM_POSES, obstacles=None) -> bytes:
    """PNG bytes of `motion_figure` (the same arguments)."""
    fig = motion_figure(robot, positions, goal, executed, title, num_poses, obstacles)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def motion_figure(robot: Robot, positions: np.ndarray, goal=None, executed: np.ndarray | None = None,
                  title: str | None = None, num_poses: int = NUM_POSES, obstacles=None) -> Figure:
    """The picture of the planned motion (positions (T, D)): in 3-D, in the plane in which the hand
    moves most and in a second plane (atp.robot.views: the top view beside a side view), every panel
    equal aspect with the same limits from the motion and the arm's reach; the executed motion's
    end-effector path (executed (N, D)) over it when given, and the scene's obstacles
    (atp.plan.obstacles.Obstacle; default the paper's table, bottle and bag for the built-in robots,
    none for another arm). Axes: [3-D, chosen plane, second plane]."""
    if obstacles is None:
        obstacles = PAPER_OBJECTS if robot.name in ROBOT_NAMES else ()
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != robot.dof or positions.shape[0] < 2:
        raise InvalidArgumentError(f"positions: expected (T, {robot.dof}), got {positions.shape}", field="positions")
    planned_path = robot.fk(positions)
    goal = planned_path[-1] if goal is None else np.asarray(goal, dtype=np.float64)
    idx = np.unique(np.linspace(0, positions.shape[0] - 1, num_poses).round().astype(int))
    arms = arm_points(robot, positions[idx])
    exec_path = final_arm = None
    if executed is not None and len(executed):
        executed = np.asarray(executed, dtype=np.float64)
        if executed.ndim != 2 or executed.shape[1] != robot.dof:
            raise InvalidArgumentError(f"executed: expected (N, {robot.dof}), got {executed.shape}", field="executed")
        exec_path = robot.fk(executed)
        final_arm = arm_points(robot, executed[-1:])[0]
    hand = planned_path if exec_path is None else np.concatenate([planned_path, exec_path])
    shown = [arms.reshape(-1, 3), goal[None]] + ([] if final_arm is None else [final_arm])
    view = robot_view(robot, hand, show=np.concatenate(shown))

    fig = Figure(figsize=(15, 5.4))
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    panels = ((ax3, None), (fig.add_subplot(1, 3, 2), view.plane), (fig.add_subplot(1, 3, 3), view.other_plane))
    for ax, plane in panels:
        _scene(ax, plane, obstacles, view.limits)

        def draw(pts, **kw):
            if plane is None:
                ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], **kw)
            else:
                ax.plot(pts[:, plane[0]], pts[:, plane[1]], **kw)

        for k, arm in enumerate(arms):
            shade = 0.75 - 0.65 * k / max(1, len(arms) - 1)
            draw(arm, color=(shade, shade, shade), lw=2.5, marker="o", ms=3)
        draw(planned_path, color="tab:blue", lw=1.5, label="planned end-effector path")
        if exec_path is not None:
            draw(exec_path, color="tab:orange", lw=1.2, ls="--", label="executed end-effector path")
            draw(final_arm, color="tab:orange", lw=1.5, marker="o", ms=3, alpha=0.8, label="executed final pose")
        g = goal[None]
        draw(g, color="tab:red", marker="*", ms=14, ls="", label="goal")
        if plane is None:
            continue
        (h_lo, h_hi), (v_lo, v_hi) = view.plane_limits(plane)
        ax.set_xlim(h_lo, h_hi)
        ax.set_ylim(v_lo, v_hi)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(axis_label(plane[0]))
        ax.set_ylabel(axis_label(plane[1]))
        ax.set_title(plane_title(plane) + (": the hand moves most in it" if plane == view.plane else ""), fontsize=10)
        ax.grid(alpha=0.3)
    ax3.set_xlabel(axis_label(0))
    ax3.set_ylabel(axis_label(1))
    ax3.set_zlabel(axis_label(2))
    ax3.set_xlim(*view.limits[0])
    ax3.set_ylim(*view.limits[1])
    ax3.set_zlim(*view.limits[2])
    ax3.set_box_aspect((1.0, 1.0, 1.0))
    ax3.view_init(elev=view.elevation_deg, azim=view.azimuth_deg)
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    handles, labels = panels[1][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.09, 1.0, 0.95 if title else 1.0))
    return fig


def render_png_from_docs(robot: Robot, plan: dict, executed: dict | None = None, title: str | None = None,
                         obstacles=None) -> bytes:
    """PNG bytes from wire documents: a plan reply (or trajectory) and optionally an execution report."""
    traj = parse_trajectory(plan, robot)
    exec_q = None
    if executed is not None:
        try:
            exec_q = np.asarray(executed["executed"]["positions"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise InvalidArgumentError("executed must be an execution report with executed.positions",
                                       field="executed") from None
    return render_motion(robot, traj.positions, traj.goal, exec_q, title, obstacles=obstacles)


def save_png(path, png: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path
