"""SIMULATED's knobs (request fields), their documented defaults and ranges, and the search's cost."""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.errors import InvalidRequest, quoted
from planner.types import SEARCH_SPACES, SearchSettings

# The joint line's: on every draw measured it held more runs than the synergy path's search at
# the same budget (README, "SIMULATED"); "synergy" searches paper 000's space.
DEFAULT_SPACE = "joint"
# (default, lowest, highest) of each knob; DescribeHand and the README state the same.
CANDIDATES = (16, 4, 64)
SCENES = (3, 1, 8)
# Two iterations of 16 candidates x 3 scenes. On the tuning draw (pair seed 4, every third pair,
# 20 pairs) three iterations (144) held 21/60 validated runs against JOINT_LINEAR's 20, and every
# plan that held a run was a warm start: the later iterations found none, at half the time.
ROLLOUTS = (96, 4, 2048)
# 2.5 times the validator's 2 ms: the same held runs on the tuning draw as 4 ms (21/60 validated,
# 21/60 of its own scenes), a fifth faster.
TIMESTEP_S = (0.005, 0.001, 0.006)
# The most simulation one search may ask for, in steps of its planning model (rollouts x the plan
# and its hold, and every scene's close and settle, over the timestep): 2400 simulated seconds at
# the default 5 ms. Two threads of this machine step the medium ball's scene 52,000-68,000 times a
# second (python -m planner.bench.simulated), so the cap bounds a search to about 10 s of wall time
# at any timestep.
MAX_SEARCH_STEPS = 480_000
# And one iteration's batch (candidates x scenes rows, each its settled start and its rollout):
# 72 doubles a row-step on the iCub (52 of state, 20 of sensors), so about 140 MB at most; the
# default batch is 48 x 940 = 45,000.
MAX_ITERATION_ROW_STEPS = 250_000
# The search's scenes are the request seed's perturbations from this run index on: the
# validation's are 0 .. runs - 1 (at most MAX_RUNS = 16), so the two never share one.
FIRST_SCENE_RUN = 1000
# Each candidate is held this long after its last waypoint (the validator holds 1.5 s): long
# enough for the at-rest window (0.5 s) and a slide to show, a third of the cost.
SEARCH_HOLD_S = 0.6
ELITE_FRACTION = 0.25  # of each iteration's candidates, the best kept to refit the distribution
SYNERGY_KNOTS = 5  # latent offsets at this many interior knots: 10 numbers for a 2-D latent
JOINT_KNOTS = 3  # motor offsets at this many: 27 numbers on the iCub, 63 on the Shadow hand
# The sampling spread at the start, relative to the path's own length in its space (the latent
# distance between the two grasps; per motor, its change from the initial to the target grasp),
# with a floor, and the squeeze of the flexion motors along the path.
LATENT_SIGMA = 0.3
LATENT_SIGMA_FLOOR = 0.05
JOINT_SIGMA = 0.25
JOINT_SIGMA_FLOOR_DEG = 2.0
SQUEEZE_SIGMA_DEG = 4.0
MIN_SIGMA_FRACTION = 0.1  # the spread never shrinks below this fraction of its start
# The cost of one run (Validator.outcome), 0 for a run that holds with margin to spare: a broken
# held rule costs FAIL_COST; the distances from the bounds rank candidates that fail alike.
FAIL_COST = 3.0
OFF_PATH_CAP = 3.0
GRIP_WEIGHT = 2.0
SPEED_WEIGHT = 0.2
SPEED_CAP = 5.0
# Smoothness: JUMP_WEIGHT x (sum of squared joint jumps / the joint line's - 1), the joint line
# being the least sum for the two ends.
JUMP_WEIGHT = 0.1


@dataclass(frozen=True)
class SearchConfig:
    """SearchSettings checked and defaulted."""

    space: str
    candidates: int
    scenes: int
    rollouts: int
    timestep_s: float

    @property
    def iterations(self) -> int:
        return max(1, self.rollouts // (self.candidates * self.scenes))

    @property
    def n_elite(self) -> int:
        return max(2, round(ELITE_FRACTION * self.candidates))


def _integer(value: int | None, knob: tuple[int, int, int], field: str) -> int:
    default, lo, hi = knob
    if value is None or value == 0:
        return default
    if not lo <= value <= hi:
        raise InvalidRequest(field, f"{value} is outside [{lo}, {hi}] (0 or unset means {default})")
    return int(value)


def resolve_search(settings: SearchSettings | None, field: str = "search") -> SearchConfig:
    """The knobs checked against their ranges (InvalidRequest naming ``field``.knob), defaults for the unset."""
    s = settings or SearchSettings()
    space = s.space or DEFAULT_SPACE
    if space not in SEARCH_SPACES:
        raise InvalidRequest(f"{field}.space", f"unknown search space {quoted(space)}; valid: {', '.join(SEARCH_SPACES)}")
    candidates = _integer(s.candidates, CANDIDATES, f"{field}.candidates")
    scenes = _integer(s.scenes, SCENES, f"{field}.scenes")
    rollouts = _integer(s.rollouts, ROLLOUTS, f"{field}.rollouts")
    if rollouts < candidates * scenes:
        raise InvalidRequest(
            f"{field}.rollouts", f"{rollouts} is fewer than one iteration's {candidates} candidates x {scenes} scenes"
        )
    default, lo, hi = TIMESTEP_S
    timestep_s = default if s.timestep_s is None or s.timestep_s == 0 else s.timestep_s
    if not (math.isfinite(timestep_s) and lo <= timestep_s <= hi):
        raise InvalidRequest(f"{field}.timestep_s", f"{timestep_s} s is outside [{lo}, {hi}] s (0 or unset means {default} s)")
    return SearchConfig(space, candidates, scenes, rollouts, float(timestep_s))
