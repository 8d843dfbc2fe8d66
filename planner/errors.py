"""One exception tree for planning. The service maps each class to one gRPC status code."""

from __future__ import annotations

# How much of a client's string an error message or a log line quotes: enough to recognise it,
# never enough to push a status past what a client accepts (gRPC refuses details past ~8 KB).
MAX_QUOTED_CHARS = 64


def clipped(value: object, limit: int = MAX_QUOTED_CHARS) -> str:
    """A client's string cut to ``limit`` characters, its full length said when cut."""
    text = str(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def quoted(value: object, limit: int = MAX_QUOTED_CHARS) -> str:
    """A client's string as error messages quote it: clipped, then Python-quoted, so control and
    other non-printable characters are escaped (a newline cannot start a forged log line)."""
    return repr(clipped(value, limit))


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


class Unavailable(PlanningError):
    """No worker can run the request now: the worker process running it died (it is being
    replaced) or the server is shutting down. Plans are pure functions, so retrying is safe."""


class Overloaded(PlanningError):
    """The server has as many requests in flight as it accepts; try again later."""
