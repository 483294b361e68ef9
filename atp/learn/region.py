"""A model's goal region: where its training goals went, and so where it plans.

The region is read off the augmented training goals: the box of their `percentiles` (per axis) and a
subsample of the goals inside it. A goal is in the region when it lies within `margin_m` of one of
those training goals: the model generalises around what it saw, not across the room. The service
refuses goals outside it (naming the region); the report measures the decoder over a grid of it.

Models written before regions existed carry none in their manifest; they get the paper's workspace
box with the margin the planner used then (`legacy_region`).

Shapes: goals (G, 3) m, base frame; box_m (3, 2) [lower, upper] per axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atp.constants import (GOAL_REGION_MARGIN_M, GOAL_REGION_PERCENTILES, GOAL_REGION_POINTS,
                           LEGACY_WORKSPACE_MARGIN_M, PAPER_WORKSPACE_BOX_M)
from atp.errors import InvalidArgumentError

# Grid goals of the report are kept when a training goal lies this close (m): inside the region, not on
# its margin, so that the decoder is measured where it was trained.
GRID_INSIDE_M = 0.03
MIN_GRID_GOALS = 8


@dataclass(frozen=True)
class GoalRegion:
    """box_m (3, 2) m; points_m (P, 3) m training goals (None for the legacy box region); margin_m:
    how far from the nearest training goal (or from the box, legacy) a goal may lie."""

    box_m: np.ndarray
    margin_m: float
    points_m: np.ndarray | None
    source: str

    @property
    def center_m(self) -> np.ndarray:
        """(3,) m: the training goal nearest the box centre (the box centre for the legacy region)."""
        mid = self.box_m.mean(axis=1)
        if self.points_m is None:
            return mid
        return self.points_m[np.argmin(np.linalg.norm(self.points_m - mid, axis=1))]

    def distance_m(self, goals) -> np.ndarray | float:
        """Distance (m) of goals (..., 3) to the nearest training goal (legacy: to the box)."""
        g = np.asarray(goals, dtype=np.float64)
        flat = g.reshape(-1, 3)
        if self.points_m is None:
            outside = np.maximum(self.box_m[:, 0] - flat, 0) + np.maximum(flat - self.box_m[:, 1], 0)
            d = np.linalg.norm(outside, axis=1)
        else:
            d = np.sqrt(((flat[:, None, :] - self.points_m[None]) ** 2).sum(-1).min(axis=1))
        return float(d[0]) if g.ndim == 1 else d.reshape(g.shape[:-1])

    def contains(self, goals) -> np.ndarray | bool:
        d = self.distance_m(goals)
        return bool(d <= self.margin_m) if np.ndim(d) == 0 else d <= self.margin_m

    def describe(self) -> str:
        box = [[round(float(lo), 3), round(float(hi), 3)] for lo, hi in self.box_m]
        if self.points_m is None:
            return f"the workspace box {box} m (+{self.margin_m} m)"
        return (f"within {self.margin_m} m of its training goals, which span the box {box} m "
                f"({self.source})")

    def grid(self, per_axis: int = 5) -> np.ndarray:
        """Goals on a regular per_axis^3 grid over the box, inside the region -> (G, 3) m. For a region
        of training goals, grid goals with no training goal within GRID_INSIDE_M are dropped; if fewer
        than MIN_GRID_GOALS remain (a thin region), training goals stand in."""
        axes = [np.linspace(lo, hi, per_axis) for lo, hi in self.box_m]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        if self.points_m is None:
            return g
        keep = g[self.distance_m(g) <= GRID_INSIDE_M]
        if len(keep) >= MIN_GRID_GOALS:
            return keep
        idx = np.linspace(0, len(self.points_m) - 1, min(per_axis**3, len(self.points_m))).astype(int)
        return self.points_m[idx]

    def to_dict(self) -> dict:
        return {"box_m": np.round(self.box_m, 5).tolist(), "margin_m": self.margin_m, "source": self.source,
                "points_m": None if self.points_m is None else np.round(self.points_m, 5).tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "GoalRegion":
        try:
            box = np.asarray(d["box_m"], dtype=np.float64)
            pts = None if d.get("points_m") is None else np.asarray(d["points_m"], dtype=np.float64)
            margin = float(d["margin_m"])
        except (KeyError, TypeError, ValueError) as e:
            raise InvalidArgumentError(f"goal_region: malformed ({type(e).__name__}: {e})", field="goal_region") from None
        if box.shape != (3, 2) or (pts is not None and (pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0)):
            raise InvalidArgumentError("goal_region: box_m must be (3, 2) and points_m (P, 3)", field="goal_region")
        return cls(box_m=box, margin_m=margin, points_m=pts, source=str(d.get("source", "training goals")))

    @classmethod
    def from_manifest(cls, manifest: dict) -> "GoalRegion":
        """The manifest's region, or the legacy workspace box for models that carry none."""
        d = manifest.get("goal_region")
        return legacy_region() if d is None else cls.from_dict(d)


def legacy_region() -> GoalRegion:
    return GoalRegion(box_m=np.array(PAPER_WORKSPACE_BOX_M, dtype=np.float64), margin_m=LEGACY_WORKSPACE_MARGIN_M,
                      points_m=None, source="the paper's workspace box (model without a goal region)")


def region_from_goals(goals: np.ndarray, margin_m: float = GOAL_REGION_MARGIN_M,
                      percentiles=GOAL_REGION_PERCENTILES, max_points: int = GOAL_REGION_POINTS,
                      seed: int = 0) -> GoalRegion:
    """The region of training goals (G, 3) m: their per-axis percentile box and up to max_points of the
    goals inside it (a fixed-seed subsample)."""
    goals = np.asarray(goals, dtype=np.float64)
    if goals.ndim != 2 or goals.shape[1] != 3 or len(goals) == 0 or not np.all(np.isfinite(goals)):
        raise InvalidArgumentError(f"goals: expected (G, 3) finite positions, got {goals.shape}", field="goals")
    if not margin_m > 0:
        raise InvalidArgumentError(f"goal region margin must be > 0 m, got {margin_m}", field="goal_margin_m")
    lo, hi = np.percentile(goals, percentiles, axis=0)
    box = np.stack([lo, hi], axis=1)
    inside = goals[np.all((goals >= lo) & (goals <= hi), axis=1)]
    if len(inside) == 0:
        inside = goals
    if len(inside) > max_points:
        inside = inside[np.sort(np.random.default_rng(seed).choice(len(inside), max_points, replace=False))]
    return GoalRegion(box_m=box, margin_m=float(margin_m), points_m=inside,
                      source=f"{percentiles[0]:g}-{percentiles[1]:g} percentiles of {len(goals)} training goals")
