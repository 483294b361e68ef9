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
from atp.kinematics import Robot
from atp_sim.trajectory import parse_trajectory
from atp_sim.world import (BAG_CENTER_M, BAG_HALF_EXTENTS_M, BOTTLE_CENTER_M, BOTTLE_HEIGHT_M, BOTTLE_RADIUS_M,
                           TABLE_CENTER_M, TABLE_HALF_EXTENTS_M)

NUM_POSES = 6
DPI = 100


def arm_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """q (N, D) rad -> (N, D + 2, 3) m: the base origin, each joint's origin, the end effector."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    pose, origins, _ = robot.chain.frames(q)
    base = np.zeros((q.shape[0], 1, 3))
    return np.concatenate([base, origins, pose[:, None, :3, 3]], axis=1)


def _box_edges(center, half) -> list[np.ndarray]:
    c, h = np.asarray(center), np.asarray(half)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                edges.append(corners[[i, j]])
    return edges


def _scene(ax, plane: tuple[int, int] | None) -> None:
    """Table, bottle and bag outlines; plane (i, j) projects onto those axes, None draws in 3-D."""
    items = [(TABLE_CENTER_M, TABLE_HALF_EXTENTS_M, "#9a7250"), (BAG_CENTER_M, BAG_HALF_EXTENTS_M, "#cc4c4c")]
    for center, half, color in items:
        for e in _box_edges(center, half):
            if plane is None:
                ax.plot(e[:, 0], e[:, 1], e[:, 2], color=color, lw=0.8)
            else:
                ax.plot(e[:, plane[0]], e[:, plane[1]], color=color, lw=0.8)
    bottle = np.asarray(BOTTLE_CENTER_M)
    ang = np.linspace(0, 2 * np.pi, 40)
    for dz in (-BOTTLE_HEIGHT_M / 2, BOTTLE_HEIGHT_M / 2):
        ring = np.stack([bottle[0] + BOTTLE_RADIUS_M * np.cos(ang), bottle[1] + BOTTLE_RADIUS_M * np.sin(ang),
                         np.full_like(ang, bottle[2] + dz)], 1)
        if plane is None:
            ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color="#3399e6", lw=0.8)
        else:
            ax.plot(ring[:, plane[0]], ring[:, plane[1]], color="#3399e6", lw=0.8)
    for a in (0.0, np.pi / 2, np.pi, 1.5 * np.pi):
        side = np.array([[bottle[0] + BOTTLE_RADIUS_M * np.cos(a), bottle[1] + BOTTLE_RADIUS_M * np.sin(a), z]
                         for z in (bottle[2] - BOTTLE_HEIGHT_M / 2, bottle[2] + BOTTLE_HEIGHT_M / 2)])
        if plane is None:
            ax.plot(side[:, 0], side[:, 1], side[:, 2], color="#3399e6", lw=0.8)
        else:
            ax.plot(side[:, plane[0]], side[:, plane[1]], color="#3399e6", lw=0.8)


def render_motion(robot: Robot, positions: np.ndarray, goal=None, executed: np.ndarray | None = None,
                  title: str | None = None, num_poses: int = NUM_POSES) -> bytes:
    """PNG bytes: the planned motion (positions (T, D)) in 3-D and from the side (y-z), with the
    executed motion's end-effector path (executed (N, D)) over it when given."""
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
        _scene(ax, plane)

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


def render_png_from_docs(robot: Robot, plan: dict, executed: dict | None = None, title: str | None = None) -> bytes:
    """PNG bytes from wire documents: a plan reply (or trajectory) and optionally an execution report."""
    traj = parse_trajectory(plan, robot)
    exec_q = None
    if executed is not None:
        try:
            exec_q = np.asarray(executed["executed"]["positions"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise InvalidArgumentError("executed must be an execution report with executed.positions",
                                       field="executed") from None
    return render_motion(robot, traj.positions, traj.goal, exec_q, title)


def save_png(path, png: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path
