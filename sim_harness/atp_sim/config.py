"""The simulated controller's settings: one place for its tolerances, gains and rates, with units."""

from __future__ import annotations

import re
from dataclasses import dataclass

from atp.errors import InvalidArgumentError

# A robot's name is a chunk of its keys (atp/sim/<name>/...): no '/', '*', '$', '?' or '#'.
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"

# --- safety checks before a trajectory moves the arm ------------------------------------------
# The decoder reproduces the demonstrations' start (the home posture) to a few mrad; plans made
# from elsewhere carry the arm's joints as their start constraint. Farther than this is refused.
START_TOLERANCE_RAD = 0.05
# A trajectory that replaces a running one must start at the reference state of its takeover instant:
# its first position within START_TOLERANCE_RAD, its first velocity within this (rad/s, any joint).
REPLACE_VELOCITY_TOLERANCE_RAD_S = 0.05
JOINT_LIMIT_SLACK_RAD = 1e-6         # a waypoint this far past a limit still passes (float noise)
VELOCITY_LIMIT_SLACK = 0.02          # the interpolant may exceed a velocity limit by this fraction
LIMIT_CHECK_SAMPLES_PER_S = 500      # dense samples of the interpolant checked against the limits
MAX_TRAJECTORY_DURATION_S = 600.0
MAX_WAYPOINTS = 100_000

# --- execution --------------------------------------------------------------------------------
# PyBullet's position motor, per joint: the gain is the fraction of the position error corrected per
# step; the force cap is the URDF's effort scaled, so the arm tracks to sub-mrad under gravity.
POSITION_GAIN = 1.0
VELOCITY_GAIN = 1.0
FORCE_SCALE = 1.0                    # x each joint's URDF effort limit (N m)
DEFAULT_FORCE_NM = 200.0             # for joints whose URDF has no effort limit
SETTLE_S = 0.25                      # hold the final waypoint this long after the trajectory ends
EXECUTION_GOAL_TOLERANCE_M = 1e-3    # a completed execution ends this close to the planned goal
REPORT_SAMPLE_HZ = 25.0              # the executed motion is sampled at this rate in the report

# --- state stream -----------------------------------------------------------------------------
DEFAULT_STATE_RATE_HZ = 100.0        # of simulated time
MAX_STATE_RATE_HZ = 240.0            # the physics rate: one state per step at most
REALTIME_LAG_RESET_S = 0.5           # behind the wall clock by more than this: stop catching up


@dataclass(frozen=True)
class SimConfig:
    """One simulated controller. robot: a built-in name or a URDF path (with ee_link, home (D,) rad),
    or, with model_store and model, the robot a stored model carries (its URDF copy and home); name:
    the robot's name on the keys (default: the robot's own). state_rate_hz: of simulated time;
    realtime: pace motions by the wall clock (False: as fast as possible; idle time always follows the
    wall clock). with_objects: the paper experiment's table, bottle and bag (default: for the built-in
    arms of that experiment only)."""

    robot: str = "lwr4"
    ee_link: str | None = None
    name: str | None = None
    home: tuple[float, ...] | None = None
    model_store: str | None = None
    model: str | None = None
    realtime: bool = True
    state_rate_hz: float = DEFAULT_STATE_RATE_HZ
    settle_s: float = SETTLE_S
    start_tolerance_rad: float = START_TOLERANCE_RAD
    gui: bool = False
    with_objects: bool | None = None

    def __post_init__(self):
        if not 0 < self.state_rate_hz <= MAX_STATE_RATE_HZ:
            raise InvalidArgumentError(f"state_rate_hz must be in (0, {MAX_STATE_RATE_HZ}], got {self.state_rate_hz}",
                                       field="state_rate_hz")
        if not 0 <= self.settle_s <= 10:
            raise InvalidArgumentError(f"settle_s must be in [0, 10] s, got {self.settle_s}", field="settle_s")
        if not self.start_tolerance_rad > 0:
            raise InvalidArgumentError("start_tolerance_rad must be > 0", field="start_tolerance_rad")
        if (self.model_store is None) != (self.model is None):
            raise InvalidArgumentError("model_store and model go together", field="model")
        if self.name is not None and not re.fullmatch(NAME_PATTERN, self.name):
            raise InvalidArgumentError(f"name '{self.name}' must match {NAME_PATTERN} (it is a key chunk)",
                                       field="name")
