"""The SIMULATED planner: a plan searched with the object's dynamics, in the validator's own scene.

Layout: config (the knobs' defaults and ranges, the cost's weights), paths (what is searched:
offsets of the synergy path's latent points or of the joint line's motors at a few knots, each
candidate anchored to the two grasps), cem (the cross-entropy method, no physics), simulated (the
search: warm starts, batched rollouts from the settled grasp, the smooth held rule as its cost).
MuJoCo stays in planner/validate: the search calls the validator's settled_start, continued and
outcome.
"""

from planner.search.config import SearchConfig, resolve_search
from planner.search.simulated import search_plan

__all__ = ["SearchConfig", "resolve_search", "search_plan"]
