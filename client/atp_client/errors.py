"""Errors the client raises: one class per wire error code, plus transport failures."""

from __future__ import annotations


class AtpClientError(Exception):
    """Base of every error the client raises."""


class ServiceError(AtpClientError):
    """The service answered with `reply_err`. code: one of wire.ERROR_CODES; field: the request field."""

    code = "internal"

    def __init__(self, message: str, field: str | None = None, index: int | None = None, instance: str | None = None,
                 retryable: bool = False):
        super().__init__(f"[{self.code}] {message}" + (f" (field: {field})" if field else ""))
        self.message = message
        self.field = field
        self.index = index
        self.instance = instance
        self.retryable = retryable


class InvalidArgument(ServiceError, ValueError):
    code = "invalid_argument"


class UnknownModel(ServiceError, LookupError):
    code = "unknown_model"


class UnreachableGoal(ServiceError):
    code = "unreachable_goal"


class InfeasibleConstraints(ServiceError):
    code = "infeasible_constraints"


class InternalError(ServiceError):
    code = "internal"


ERROR_CLASSES = {cls.code: cls for cls in (InvalidArgument, UnknownModel, UnreachableGoal, InfeasibleConstraints,
                                          InternalError)}


def service_error(payload: dict, instance: str | None = None) -> ServiceError:
    cls = ERROR_CLASSES.get(payload.get("code"), InternalError)
    return cls(str(payload.get("message", "")), field=payload.get("field"), index=payload.get("index"),
               instance=instance, retryable=bool(payload.get("retryable", False)))


class ServiceUnavailable(AtpClientError):
    """No service instance answered (none running, or none reachable with these zenoh settings)."""


class ServiceTimeout(AtpClientError, TimeoutError):
    """A query got no (complete) answer within its timeout, on every instance tried."""


class ProtocolError(AtpClientError):
    """A reply that does not follow the wire contract."""
