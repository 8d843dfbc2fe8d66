"""Plan a regrasp: resolve the request against the hand, walk the synergy space, measure the plan."""

from planner.planning.context import HandContext, ServedHands, load_context, load_hands, placements_searched
from planner.planning.plan import plan_regrasp, start_compiling, validate_trajectory

__all__ = ["HandContext", "ServedHands", "load_context", "load_hands", "placements_searched", "plan_regrasp", "start_compiling", "validate_trajectory"]
