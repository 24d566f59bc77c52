"""Which HTTP status each error family answers with: one table for the API's handlers and the bus's
replies, so a command refused on either says the same thing."""

from __future__ import annotations

from backend.errors import (
    AppCommandError,
    AuthError,
    ControlError,
    InvalidRequestError,
    LoginThrottledError,
    MixedScriptNameError,
    NameTakenError,
    NotFoundError,
    NotReadyError,
    PepperGraspError,
    RobotError,
    SessionStateError,
    TargetRejected,
)

# The most specific class of an error wins.
ERROR_STATUS: dict[type[Exception], int] = {
    AuthError: 401,  # not logged in
    ControlError: 403,  # someone else controls the robot
    AppCommandError: 409,  # not now
    SessionStateError: 409,
    NameTakenError: 409,
    LoginThrottledError: 429,  # too many wrong tokens from this client: wait (Retry-After)
    NotFoundError: 404,  # no such session, frame or report
    InvalidRequestError: 422,
    NotReadyError: 503,  # nothing to show yet
    TargetRejected: 422,  # a target the planner cannot use
    MixedScriptNameError: 422,  # a name that could pass for another's
    RobotError: 503,  # the robot is not answering
    PepperGraspError: 409,
}


def status_of(error: BaseException) -> int:
    """The status for an error: its own class's, else its nearest base's; 500 for one the product did not raise."""
    for cls in type(error).__mro__:
        if cls in ERROR_STATUS:
            return ERROR_STATUS[cls]
    return 500
