"""Domain errors. Each maps one-to-one onto a wire error code (DESIGN.md, wire contract v1)."""

from __future__ import annotations


class AtpError(Exception):
    """Base of every error atp raises on purpose. `code` is the wire error code."""

    code = "internal"

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.message = message
        self.field = field

    def to_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "field": self.field}


class InvalidArgumentError(AtpError, ValueError):
    """A value has the wrong type, shape, range or is not finite."""

    code = "invalid_argument"


class DemonstrationFileError(InvalidArgumentError):
    """A demonstrations file is refused; the message names the file, the demonstration and the field."""

    def __init__(self, path: str, message: str, demo: int | None = None, field: str | None = None):
        where = f"{path}"
        if demo is not None:
            where += f", demonstration {demo}"
        if field is not None:
            where += f", field '{field}'"
        super().__init__(f"{where}: {message}", field=field)
        self.path = path
        self.demo = demo


class UnknownModelError(AtpError, LookupError):
    code = "unknown_model"


class ModelStoreError(AtpError):
    """A model version on disk is corrupt, incomplete or does not match its manifest."""

    code = "internal"


class UnreachableGoalError(AtpError):
    """The goal cannot be reached: outside the workspace, or projection stalled away from it."""

    code = "unreachable_goal"

    def __init__(self, message: str, best_distance_m: float | None = None, field: str | None = "goal"):
        super().__init__(message, field=field)
        self.best_distance_m = best_distance_m


class InfeasibleConstraintsError(AtpError):
    """Constraints contradict each other (or the joint limits) and cannot all be met."""

    code = "infeasible_constraints"

    def __init__(self, message: str, best_distance_m: float | None = None, field: str | None = "constraints"):
        super().__init__(message, field=field)
        self.best_distance_m = best_distance_m


ERROR_CODES = ("invalid_argument", "unknown_model", "unreachable_goal", "infeasible_constraints", "internal")
