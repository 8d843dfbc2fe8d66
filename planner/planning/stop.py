"""Stopping a plan early: the client's deadline, or its cancellation, checked between stages and
inside the optimiser's and simulator's loops."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from planner.errors import Cancelled, DeadlineExceeded


@dataclass(frozen=True)
class StopSignal:
    # time.monotonic() is CLOCK_MONOTONIC on Linux, one clock for every process on the machine,
    # so a deadline set by the server's front process holds in its worker processes too.
    deadline_monotonic_s: float | None = None
    is_cancelled: Callable[[], bool] | None = None

    def should_stop(self) -> bool:
        if self.is_cancelled is not None and self.is_cancelled():
            return True
        return self.deadline_monotonic_s is not None and time.monotonic() >= self.deadline_monotonic_s

    def time_left_s(self) -> float | None:
        """Seconds to the deadline (negative once past); None without one."""
        return None if self.deadline_monotonic_s is None else self.deadline_monotonic_s - time.monotonic()

    def raise_if_stopped(self, where: str) -> None:
        # The deadline first: gRPC also runs the call's cancel callbacks when the deadline
        # passes, so a cancelled flag after the deadline is the deadline's doing.
        if self.deadline_monotonic_s is not None and time.monotonic() >= self.deadline_monotonic_s:
            raise DeadlineExceeded(f"deadline passed during {where}")
        if self.is_cancelled is not None and self.is_cancelled():
            raise Cancelled(f"cancelled by the client during {where}")


NEVER = StopSignal()
