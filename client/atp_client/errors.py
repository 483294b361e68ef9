"""Errors the client raises: one class per wire error code, plus transport failures."""

from __future__ import annotations

# zenoh drops a query that access control denies without a word, exactly as when nothing answers the
# key: the client cannot tell the two apart, so it names both (docs/deploy.md).
NO_ANSWER_HINT = "no instance is reachable, or access control denies this key to you"
CONNECT_HINT = ("is a router or peer up at the connect endpoints? A secured cell's router refuses a link "
                "without a certificate signed by the cell's CA, or without a user and password it knows "
                "(docs/deploy.md)")


def no_answer_message(key: str, detail: str = "") -> str:
    """'no answer on <key>: no instance is reachable, or access control denies this key to you' (+ detail)."""
    return f"no answer on {key}: {NO_ANSWER_HINT}" + (f" ({detail})" if detail else "")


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
    """No service instance answered (none running, none reachable with these zenoh settings, or access
    control denies the key to this session)."""


class ConnectError(AtpClientError):
    """The zenoh session could not be opened (no router at the endpoints, or a secured router refused
    the link: no or a foreign certificate, an unknown user or a wrong password)."""


class ServiceTimeout(AtpClientError, TimeoutError):
    """A query got no (complete) answer within its timeout, on every instance tried."""


class ProtocolError(AtpClientError):
    """A reply that does not follow the wire contract."""
