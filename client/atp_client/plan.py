"""What the client returns: plans and encodings with numpy arrays, read from wire replies.

Shapes: positions (T, D) rad; velocities (T, D) rad/s; time_from_start (T,) s; goal (3,) m; z (Z,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp_client.errors import ProtocolError


@dataclass(frozen=True)
class Plan:
    joint_names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    time_from_start: np.ndarray
    duration_s: float
    stretched: bool
    goal: np.ndarray
    goal_error_m: float          # after projection
    raw_goal_error_m: float      # the decoder's own
    via_errors: tuple[float, ...]
    converged: bool
    iterations: int
    c: int
    z: np.ndarray
    model: str
    model_version: int
    instance: str
    index: int
    count: int
    timing_ms: dict
    min_clearance_m: float | None = None     # with obstacles: the arm model's smallest distance (m)
    scenes: tuple[dict, ...] = ()            # {"name", "version", "source", "obstacles"} of each scene used
    avoidance: str | None = None             # with obstacles: what the clear motion started from (wire.md)
    goal_orientation_error_rad: float | None = None       # with an orientation constraint: the angle to it at
    raw_goal_orientation_error_rad: float | None = None   # the end (rad), and the decoder's
    goal_orientation: dict | None = None                  # the target itself (wire.PlanReply)

    @classmethod
    def from_wire(cls, d: dict) -> "Plan":
        """A PlanReply dict -> Plan; ProtocolError when fields are missing or shapes disagree."""
        try:
            names = tuple(d["joint_names"])
            pos = np.asarray(d["positions"], dtype=np.float64)
            vel = np.asarray(d["velocities"], dtype=np.float64)
            tfs = np.asarray(d["time_from_start"], dtype=np.float64)
            plan = cls(joint_names=names, positions=pos, velocities=vel, time_from_start=tfs,
                       duration_s=float(d["duration_s"]), stretched=bool(d["stretched"]),
                       goal=np.asarray(d["goal"], dtype=np.float64), goal_error_m=float(d["goal_error_m"]),
                       raw_goal_error_m=float(d["raw_goal_error_m"]), via_errors=tuple(d["via_errors"]),
                       converged=bool(d["converged"]), iterations=int(d["iterations"]), c=int(d["c"]),
                       z=np.asarray(d["z"], dtype=np.float64), model=str(d["model"]["name"]),
                       model_version=int(d["model"]["version"]), instance=str(d["instance"]),
                       index=int(d["index"]), count=int(d["count"]), timing_ms=dict(d["timing_ms"]),
                       min_clearance_m=None if d.get("min_clearance_m") is None else float(d["min_clearance_m"]),
                       scenes=tuple(dict(s) for s in d.get("scenes", ())),
                       avoidance=None if d.get("avoidance") is None else str(d["avoidance"]),
                       goal_orientation_error_rad=_maybe_float(d.get("goal_orientation_error_rad")),
                       raw_goal_orientation_error_rad=_maybe_float(d.get("raw_goal_orientation_error_rad")),
                       goal_orientation=None if d.get("goal_orientation") is None else dict(d["goal_orientation"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ProtocolError(f"a plan reply that does not follow the wire contract: {type(e).__name__}: {e}") from None
        t = tfs.shape[0]
        if pos.shape != (t, len(names)) or vel.shape != pos.shape:
            raise ProtocolError(f"plan reply shapes disagree: positions {pos.shape}, velocities {vel.shape}, "
                                f"{t} times, {len(names)} joints")
        return plan

    def summary(self) -> str:
        """A few readable lines."""
        end = ", ".join(f"{v:+.3f}" for v in self.positions[-1])
        return (f"plan from {self.model}/v{self.model_version} (instance {self.instance})\n"
                f"  code c={self.c}  z=[{', '.join(f'{v:.2f}' for v in self.z)}]\n"
                f"  goal [{', '.join(f'{v:.3f}' for v in self.goal)}] m: error {self.goal_error_m * 1000:.4f} mm "
                f"after projection ({self.raw_goal_error_m * 1000:.2f} mm from the decoder), "
                f"{'converged' if self.converged else 'NOT converged'} in {self.iterations} iterations\n"
                + (f"  orientation: {self.goal_orientation_error_rad * 1000:.4f} mrad from the target "
                   f"({self.raw_goal_orientation_error_rad * 1000:.1f} mrad from the decoder)\n"
                   if self.goal_orientation_error_rad is not None else "") +
                f"  {self.positions.shape[0]} waypoints x {self.positions.shape[1]} joints over {self.duration_s:.2f} s"
                f"{' (stretched to the velocity limits)' if self.stretched else ''}\n"
                f"  final joints [rad]: [{end}]\n"
                f"  timing ms: " + ", ".join(f"{k} {v:.3f}" for k, v in self.timing_ms.items()))

    def to_dict(self) -> dict:
        return {"joint_names": list(self.joint_names), "positions": self.positions.tolist(),
                "velocities": self.velocities.tolist(), "time_from_start": self.time_from_start.tolist(),
                "duration_s": self.duration_s, "stretched": self.stretched, "goal": self.goal.tolist(),
                "goal_error_m": self.goal_error_m, "raw_goal_error_m": self.raw_goal_error_m,
                "via_errors": list(self.via_errors), "converged": self.converged, "iterations": self.iterations,
                "c": self.c, "z": self.z.tolist(), "model": {"name": self.model, "version": self.model_version},
                "instance": self.instance, "index": self.index, "count": self.count, "timing_ms": self.timing_ms,
                "min_clearance_m": self.min_clearance_m, "scenes": [dict(s) for s in self.scenes],
                "avoidance": self.avoidance, "goal_orientation_error_rad": self.goal_orientation_error_rad,
                "raw_goal_orientation_error_rad": self.raw_goal_orientation_error_rad,
                "goal_orientation": self.goal_orientation}


def _maybe_float(v) -> float | None:
    return None if v is None else float(v)


@dataclass(frozen=True)
class Encoding:
    """The latent code of a trajectory: c (most likely code), c_probs (K,), z (Z,), predicted_goal (3,) m."""

    c: int
    c_probs: np.ndarray
    z: np.ndarray
    predicted_goal: np.ndarray
    model: str
    model_version: int
    instance: str

    @classmethod
    def from_wire(cls, d: dict) -> "Encoding":
        try:
            return cls(c=int(d["c"]), c_probs=np.asarray(d["c_probs"], dtype=np.float64),
                       z=np.asarray(d["z"], dtype=np.float64),
                       predicted_goal=np.asarray(d["predicted_goal"], dtype=np.float64),
                       model=str(d["model"]["name"]), model_version=int(d["model"]["version"]),
                       instance=str(d["instance"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ProtocolError(f"an encode reply that does not follow the wire contract: {e}") from None
