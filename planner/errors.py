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


class NotSupported(PlanningError):
    """A valid request for something this build does not do (yet)."""


class ModelNotFound(PlanningError):
    """The trained synergy files for a hand are missing: run the training command."""
