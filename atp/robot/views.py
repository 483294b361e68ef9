"""Which view of a motion to draw, for arms of any size facing any way: the base-frame plane in which
the hand moves most, and axis limits from the motion and the arm's reach. atp_sim.render's
executed-motion pictures and atp.learn.report's traversals draw with it. Pure numpy: no drawing, no I/O.

Only the three labelled planes are candidates (x-y, x-z, y-z): labelled axes read better than an
oblique plane. A vertical plane is drawn with z up, the top view (x-y) with x to the right.

The reach (`reach_m`) is the sum of the lengths of the chain's fixed offsets, base to tip: the hand
can never be farther than that from the base (triangle inequality), it costs no forward kinematics,
and it is within a few percent of the largest distance sampled over the joint ranges for the lwr4,
the iiwa and the xArm 6 (the Panda: 1.32 m against 1.19 m, its offsets at right angles).

Shapes: points (N, 3) m in the robot's base frame; base (3,) m; limits (3, 2) m, [lo, hi] per base
axis x, y, z, every axis the same length (equal aspect in any panel, 2-D or 3-D).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AXES = "xyz"
PLANES = ((0, 1), (0, 2), (1, 2))       # (horizontal, vertical) axes of the candidate views
MARGIN_PER_REACH = 0.06                 # the motion's box grows by this fraction of the reach on every side
MIN_SPAN_PER_REACH = 0.3                # a view spans at least this fraction of the reach: a small motion is
                                        # not blown up to the panel's size, arms of any size look alike
# Spreads closer than this are a tie, settled for a vertical plane (an arm stands on its base: a side
# view reads better than a top view): z's spread counts this much more.
VERTICAL_PREFERENCE_M = 1e-3
# A 3-D panel's camera: from the side of the chosen plane, turned 30 degrees off its normal towards
# the +x, -y quadrant (the lwr4's picture of before: azimuth -30 for its y-z plane), or from above.
AZIMUTH_DEG = {(1, 2): -30.0, (0, 2): -60.0, (0, 1): -60.0}
ELEVATION_DEG = {(1, 2): 20.0, (0, 2): 20.0, (0, 1): 55.0}


@dataclass(frozen=True)
class View:
    """plane: the base axes (horizontal, vertical) of the plane in which the hand moves most;
    limits (3, 2) m: [lo, hi] per base axis, all the same length; spread (3,) m: the hand points'
    extent along x, y, z."""

    plane: tuple[int, int]
    limits: np.ndarray
    spread: np.ndarray

    @property
    def normal(self) -> int:
        """The axis the chosen plane leaves out (the one along which the hand moves least)."""
        return 3 - sum(self.plane)

    @property
    def name(self) -> str:
        """'x-z', 'y-z' or 'x-y'."""
        return f"{AXES[self.plane[0]]}-{AXES[self.plane[1]]}"

    @property
    def title(self) -> str:
        """'side view (x-z)' or 'top view (x-y)'."""
        return plane_title(self.plane)

    @property
    def other_plane(self) -> tuple[int, int]:
        """A second 2-D view: the top view (x-y) beside a side view, beside a top view the vertical
        plane of the horizontal axis along which the hand moves more."""
        if self.plane != (0, 1):
            return (0, 1)
        return (0, 2) if self.spread[0] >= self.spread[1] else (1, 2)

    def plane_limits(self, plane: tuple[int, int] | None = None) -> tuple[tuple[float, float], tuple[float, float]]:
        """(horizontal (lo, hi), vertical (lo, hi)) m of `plane` (default the chosen one)."""
        i, j = self.plane if plane is None else plane
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        return (float(lo[i]), float(hi[i])), (float(lo[j]), float(hi[j]))

    @property
    def azimuth_deg(self) -> float:
        return AZIMUTH_DEG[self.plane]

    @property
    def elevation_deg(self) -> float:
        return ELEVATION_DEG[self.plane]


def plane_title(plane: tuple[int, int]) -> str:
    kind = "top view" if plane == (0, 1) else "side view"
    return f"{kind} ({AXES[plane[0]]}-{AXES[plane[1]]})"


def axis_label(axis: int) -> str:
    return f"{AXES[axis]} (m)"


def choose_plane(spread: np.ndarray) -> tuple[int, int]:
    """spread (3,) m along x, y, z -> the plane (i, j) of the two largest: the axis of least spread is
    left out (a tie within VERTICAL_PREFERENCE_M keeps z)."""
    spread = np.asarray(spread, dtype=np.float64)
    drop = int(np.argmin(spread + np.array([0.0, 0.0, VERTICAL_PREFERENCE_M])))
    return PLANES[2 - drop]


def view_limits(points: np.ndarray, reach_m: float, base=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Equal-length axis limits (3, 2) m that contain points (N, 3) m with a margin of
    MARGIN_PER_REACH * reach on every side, span at least MIN_SPAN_PER_REACH * reach, and stay within
    the box of the arm's reach around base (3,) m (plus the margin) when the points do."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    base = np.asarray(base, dtype=np.float64)
    reach = float(reach_m)
    if not reach > 0.0 or not np.isfinite(reach):
        raise ValueError(f"reach_m: expected a positive length, got {reach_m}")
    if pts.shape[0] == 0:
        pts = base[None]
    margin = MARGIN_PER_REACH * reach
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    half = max(float((hi - lo).max()) / 2.0 + margin, MIN_SPAN_PER_REACH * reach / 2.0)
    # The reach box: every hand point lies in it; points beyond (a reach given too small) widen it.
    bound = max(reach, float(np.abs(pts - base).max())) + margin
    half = min(half, bound)
    # Moved back into the reach box, the window still holds the points with their margin: it moves
    # only when wider than the points need (its minimum span), by less than that slack.
    centre = np.clip((lo + hi) / 2.0, base - bound + half, base + bound - half)
    return np.stack([centre - half, centre + half], axis=1)


def choose_view(hand_points: np.ndarray, reach_m: float, base=(0.0, 0.0, 0.0), show: np.ndarray | None = None) -> View:
    """The view of a motion (or several): hand_points (N, 3) m choose the plane (the two axes along
    which they spread most); the limits contain them and show (M, 3) m (what else is drawn: the arm's
    joints, a goal, a region's corners; it does not choose the plane). reach_m: the arm's reach from
    base (3,) m (`reach_m`)."""
    hand = np.asarray(hand_points, dtype=np.float64).reshape(-1, 3)
    extra = np.zeros((0, 3)) if show is None else np.asarray(show, dtype=np.float64).reshape(-1, 3)
    spread = np.ptp(hand, axis=0) if hand.shape[0] else np.zeros(3)
    return View(plane=choose_plane(spread), limits=view_limits(np.concatenate([hand, extra]), reach_m, base),
                spread=spread)


def reach_m(robot) -> float:
    """An arm's reach (m) from its base frame's origin: the sum of the lengths of its chain's fixed
    offsets (robot: atp.robot.kinematics.Robot), an upper bound on the hand's distance from the base."""
    chain = robot.chain
    return float(np.linalg.norm(chain.static[:, :3, 3], axis=1).sum() + np.linalg.norm(chain.tail[:3, 3]))


def robot_view(robot, hand_points: np.ndarray, show: np.ndarray | None = None) -> View:
    """choose_view for a robot (atp.robot.kinematics.Robot): its reach, its base at the origin."""
    return choose_view(hand_points, reach_m(robot), np.zeros(3), show)
