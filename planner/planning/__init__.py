"""Plan a regrasp: resolve the request against the hand, walk the synergy space, measure the plan."""

from planner.planning.context import HandContext, load_context
from planner.planning.plan import plan_regrasp, validate_trajectory

__all__ = ["HandContext", "load_context", "plan_regrasp", "validate_trajectory"]
