"""Pictures of a plan or an executed motion, as in the paper's figures: the arm drawn as its chain of
joint origins at several instants (fading from start to end), the end-effector path, the goal, and
the table with the objects' stand-ins. Matplotlib's Agg canvas: headless, no PyBullet needed.

Shapes: positions (T, D) rad; executed (N, D) rad; goal (3,) m.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.backends.backend_agg import FigureCanvasAgg

from atp.errors import InvalidArgumentError
from atp.robot.kinematics import Robot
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


def _scene(ax, plane: tuple[int, int] | None, obstacles) -> None:
    """Obstacle outlines; plane (i, j) projects onto those axes, None draws in 3-D."""
    for o in obstacles:
        for e in obstacle_lines(o):
            if plane is None:
                ax.plot(e[:, 0], e[:, 1], e[:, 2], color=_colour(o), lw=0.8)
            else:
                ax.plot(e[:, plane[0]], e[:, plane[1]], color=_colour(o), lw=0.8)


def render_motion(robot: Robot, positions: np.ndarray, goal=None, executed: np.ndarray | None = None,
                  title: str | None = None, num_poses: int = NUM_POSES, obstacles=PAPER_OBJECTS) -> bytes:
    """PNG bytes: the planned motion (positions (T, D)) in 3-D and from the side (y-z), with the
    executed motion's end-effector path (executed (N, D)) over it when given, and the scene's obstacles
    (atp.plan.obstacles.Obstacle; default the paper's table, bottle and bag)."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != robot.dof or positions.shape[0] < 2:
        raise InvalidArgumentError(f"positions: expected (T, {robot.dof}), got {positions.shape}", field="positions")
    planned_path = robot.fk(positions)
    goal = planned_path[-1] if goal is None else np.asarray(goal, dtype=np.float64)
    idx = np.unique(np.linspace(0, positions.shape[0] - 1, num_poses).round().astype(int))
    arms = arm_points(robot, positions[idx])
    exec_path = None
    if executed is not None and len(executed):
        executed = np.asarray(executed, dtype=np.float64)
        if executed.ndim != 2 or executed.shape[1] != robot.dof:
            raise InvalidArgumentError(f"executed: expected (N, {robot.dof}), got {executed.shape}", field="executed")
        exec_path = robot.fk(executed)
        final_arm = arm_points(robot, executed[-1:])[0]

    fig = Figure(figsize=(11, 5))
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    for ax, plane in ((ax3, None), (ax2, (1, 2))):
        _scene(ax, plane, obstacles)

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
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_xlim(-0.5, 0.5)
    ax3.set_ylim(-1.0, 0.2)
    ax3.set_zlim(-0.05, 1.0)
    ax3.view_init(elev=20, azim=-30)
    ax2.set_xlabel("y (m)")
    ax2.set_ylabel("z (m)")
    ax2.set_aspect("equal")
    ax2.set_title("side view")
    ax2.legend(loc="upper right", fontsize=8)
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def render_png_from_docs(robot: Robot, plan: dict, executed: dict | None = None, title: str | None = None,
                         obstacles=PAPER_OBJECTS) -> bytes:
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
