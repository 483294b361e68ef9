"""The page's default camera, from what the model's arm does: it looks across the plane in which the
hand moves most (of x-y, x-z, y-z, the rule atp.robot.views uses for the pictures; the page cannot
import atp), from a distance set by the arm's reach, turned off that plane's normal so that the arm
reads in 3-D. Pure numpy.

The reach (`chain_reach_m`) is the sum of the lengths of the chain's fixed offsets, base to tip: an
upper bound on the hand's distance from the base, with no forward kinematics (atp.robot.views.reach_m).

Shapes: points (N, 3) m in the URDF's base frame, z up; base (3,) m; position, look_at (3,) m.
"""

from __future__ import annotations

import numpy as np

VIEWER_FOV_RAD = np.radians(75.0)         # viser's (three.js') default vertical field of view
DISTANCE_PER_REACH = 1.1                  # the camera this many reaches from what it looks at (the lwr4:
                                          # 1.3 m, the page's fixed camera of before)
FIT_MARGIN = 1.2                          # and at least far enough that the points fit the view, with this margin
AZIMUTH_OFF_NORMAL_DEG = 30.0             # turned off the plane's normal, away from the hand's side
SIDE_ELEVATION_DEG = 25.0                 # looking across a vertical plane, from a little above
TOP_ELEVATION_DEG = 60.0                  # looking down on the x-y plane
# Spreads closer than this are a tie, settled for a vertical plane (z's spread counts this much more).
VERTICAL_PREFERENCE_M = 1e-3


def chain_reach_m(fk) -> float:
    """An arm's reach (m) from its base: the sum of the lengths of its chain's fixed offsets (fk: an
    atp_ui.kinematics.ChainFK)."""
    return float(sum(np.linalg.norm(np.asarray(s.origin, dtype=np.float64)[:3, 3]) for s in fk.steps))


def plane_normal(spread) -> int:
    """spread (3,) m along x, y, z -> the axis the hand moves least along (a tie within
    VERTICAL_PREFERENCE_M keeps z in the plane)."""
    return int(np.argmin(np.asarray(spread, dtype=np.float64) + np.array([0.0, 0.0, VERTICAL_PREFERENCE_M])))


def default_camera(points, reach_m: float, base=(0.0, 0.0, 0.0),
                   fov_rad: float = VIEWER_FOV_RAD) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), look_at (3,)) m of a camera on a motion's hand points (N, 3) m (the
    demonstrations' or a plan's hand paths) of an arm with reach reach_m (m) from base (3,) m.

    It looks at the middle of the box holding the points and the base (the whole arm), along the
    normal of the plane in which the points spread most: from +x for a y-z plane, from -y for an x-z
    plane, turned AZIMUTH_OFF_NORMAL_DEG towards the base's side and raised SIDE_ELEVATION_DEG; for
    the x-y plane from above (TOP_ELEVATION_DEG), from behind the base. Its distance is
    DISTANCE_PER_REACH reaches, or more if the box would not fit a fov_rad (vertical) view."""
    base = np.asarray(base, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not reach_m > 0.0 or not np.isfinite(reach_m):
        raise ValueError(f"reach_m: expected a positive length, got {reach_m}")
    if pts.shape[0] == 0:
        pts = base[None]
    box = np.concatenate([pts, base[None]])
    lo, hi = box.min(axis=0), box.max(axis=0)
    look_at = (lo + hi) / 2.0
    offset = pts.mean(axis=0) - base                     # where the hand works, seen from the base
    normal = plane_normal(np.ptp(pts, axis=0))
    if normal == 2:
        horizontal = -offset * np.array([1.0, 1.0, 0.0])
        n = np.linalg.norm(horizontal)
        horizontal = horizontal / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
        el = np.radians(TOP_ELEVATION_DEG)
        direction = np.cos(el) * horizontal + np.array([0.0, 0.0, np.sin(el)])
    else:
        face = np.zeros(3)
        face[normal] = 1.0 if normal == 0 else -1.0       # from +x across y-z, from -y across x-z
        side_axis = 1 - normal                            # the plane's horizontal axis
        side = np.zeros(3)
        side[side_axis] = -1.0 if offset[side_axis] > 0.0 else 1.0     # towards the base's side
        az, el = np.radians(AZIMUTH_OFF_NORMAL_DEG), np.radians(SIDE_ELEVATION_DEG)
        direction = np.cos(el) * (np.cos(az) * face + np.sin(az) * side) + np.array([0.0, 0.0, np.sin(el)])
    fit = FIT_MARGIN * float((hi - lo).max()) / 2.0 / np.tan(fov_rad / 2.0)
    distance = max(DISTANCE_PER_REACH * float(reach_m), fit)
    return look_at + distance * direction, look_at
