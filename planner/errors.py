"""One exception tree for planning. The service maps each class to one gRPC status code."""

from __future__ import annotations


class PlanningError(Exception):
    """Base of every error the planning code raises on purpose."""


class InvalidRequest(PlanningError):
    """A request field is wrong. ``field`` names it the way the proto does (``initial.joints``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message

    def __reduce__(self):
        # Errors cross the worker-process boundary pickled; keep both constructor arguments.
        return (type(self), (self.field, self.message))


class ModelNotFound(PlanningError):
    """The trained synergy files for a hand are missing: run the training command."""


class Stopped(PlanningError):
    """Planning stopped on request: the client's deadline passed or it cancelled."""


class DeadlineExceeded(Stopped):
    """The client's deadline passed before the plan was done."""


class Cancelled(Stopped):
    """The client cancelled the call."""


class Overloaded(PlanningError):
    """The server has as many requests in flight as it accepts; try again later."""
