"""Plan-validate-repair: a validated plan that drops the object is replanned with other
candidates, each validated, and the best one answered, with every attempt's verdict.

The candidates are what the simulator rewards (report/measurements.md): for a conditional
model decoded below the object's label, that label itself (offset 0, which holds more than the
paper's -0.5 on every draw measured here), the straight line in joint space (JOINT_LINEAR, which
held more runs than OPTIMISED on every draw), then a firmer grip (the size offset lowered further),
the grip term of OPTIMISED switched on (the holding fingers kept near the object), the optimiser
for a straight-line plan, and a slower execution (the same waypoints over more time). They are
tried in that order, cheapest first, until one holds every run or the request's time is nearly
spent, or until neither the request nor the leading candidates (the own label, the joint
line) have held a single run (nothing_held: the later candidates refine a plan that nearly
holds), and last SIMULATED (last_resort), the search with the physics in the loop, whatever held
before; the answer is the first that held every run, else the one with the most held runs (then the larger grip margin). When a run lost the object before the plan began (the settle), and
every candidate would lose it too (settle_decides), nothing is tried: no plan can repair that.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import NamedTuple

from planner.planning.context import HandContext
from planner.errors import DeadlineExceeded, InvalidRequest
from planner.planning.spec import STEP_S_RANGE, ResolvedRequest, check_search_cost
from planner.planning.stop import StopSignal
from planner.search.config import resolve_search
from planner.types import OptimiserWeights, PlannerKind, RegraspPlan, RepairAttempt

# The candidates' changes, relative to the request.
OWN_LABEL_OFFSET = 0.0  # tried first when the request decodes below the object's label
FIRMER_OFFSETS = (-0.25, -0.5)  # added to the request's size offset
GRIP_WEIGHTS = (5.0, 50.0)  # OPTIMISED's grip term (off by default)
SLOWER_FACTOR = 1.5  # step_s times this, within the accepted range
OWN_LABEL_CHANGE = f"size offset {OWN_LABEL_OFFSET:+.2f}"
JOINT_LINE_CHANGE = "JOINT_LINEAR instead"
SIMULATED_CHANGE = "SIMULATED instead"
# A candidate is started only while at least this many times the first attempt's duration is
# left before the deadline: its answer would otherwise come too late to be of use.
TIME_MARGIN = 1.5


class Candidate(NamedTuple):
    change: str  # what differs from the request
    request: ResolvedRequest  # the resolved request to plan
    # Tried before the stop rule (nothing_held) may end a repair: it holds differently from the
    # request (the object's own label, the joint-space line), where the others refine it.
    leading: bool = False


def _attempt(change: str, plan: RegraspPlan, resolved: ResolvedRequest, chosen: bool = False) -> RepairAttempt:
    validation = plan.validation
    weights = resolved.weights if resolved.weights is not None else OptimiserWeights()
    return RepairAttempt(
        change=change,
        planner=plan.planner,
        size_offset=resolved.decode_offset,
        grip_weight=weights.grip if plan.planner == PlannerKind.OPTIMISED else 0.0,
        step_s=resolved.step_s,
        held_runs=validation.held_runs,
        runs=validation.runs,
        failed_rule=validation.failed_rule,
        grip_margin_n=validation.grip_margin_n,
        chosen=chosen,
    )


def candidates(resolved: ResolvedRequest, ctx: HandContext) -> list[Candidate]:
    """The candidates in the order they are tried, each the request with what it changes replaced;
    with the request itself at most spec.MAX_REPAIR_ATTEMPTS, which the cost limit counts."""
    out: list[Candidate] = []
    conditional = resolved.planner != PlannerKind.JOINT_LINEAR and ctx.synergies[resolved.model].conditional
    lo, hi = ctx.hand.size_label_range
    offset = resolved.size_offset
    if conditional and offset < OWN_LABEL_OFFSET:
        out.append(Candidate(OWN_LABEL_CHANGE, replace(resolved, size_offset=OWN_LABEL_OFFSET), leading=True))
    if resolved.planner != PlannerKind.JOINT_LINEAR:
        # the straight line in joint space: no model, the cheapest plan there is
        out.append(Candidate(JOINT_LINE_CHANGE, replace(resolved, planner=PlannerKind.JOINT_LINEAR), leading=True))
    if conditional:
        for extra in FIRMER_OFFSETS:
            firmer = replace(resolved, size_offset=offset + extra)
            if lo <= firmer.decode_condition.size_label <= hi:
                out.append(Candidate(f"size offset {offset + extra:+.2f}", firmer))
    if resolved.planner == PlannerKind.OPTIMISED:
        weights = resolved.weights if resolved.weights is not None else OptimiserWeights()
        for grip in GRIP_WEIGHTS:
            if grip > weights.grip:
                out.append(Candidate(f"grip weight {grip:g}", replace(resolved, weights=replace(weights, grip=grip))))
    elif resolved.model in ctx.synergies:
        # a JOINT_LINEAR request keeps its size offset for the model to decode at; a model the
        # size label does not condition was resolved at offset 0
        out.append(Candidate("OPTIMISED instead", replace(
            resolved, planner=PlannerKind.OPTIMISED, weights=OptimiserWeights(), solver="osqp",
        )))
    slower = min(resolved.step_s * SLOWER_FACTOR, STEP_S_RANGE[1])
    if resolved.steps > 0 and slower > resolved.step_s:
        out.append(Candidate(f"step_s {slower:g} s", replace(resolved, step_s=slower)))
    return out


def last_resort(resolved: ResolvedRequest, ctx: HandContext) -> Candidate | None:
    """SIMULATED with its default knobs, tried when every cheaper candidate failed: it searches
    with the object's dynamics (planner/search/), seconds where the others take milliseconds, and
    even where nothing else held a run (it warm-starts from LINEAR, JOINT_LINEAR and OPTIMISED).
    None for a SIMULATED request, and where the default search is past its cost limits for this
    plan (a long one): the request never asked for a search, so it is not refused for one."""
    if resolved.planner == PlannerKind.SIMULATED:
        return None
    candidate = replace(
        resolved, planner=PlannerKind.SIMULATED, search=resolve_search(None),
        weights=resolved.weights or OptimiserWeights(), solver="osqp", anchored=True,
    )
    try:
        check_search_cost(candidate.search, candidate.times_s, ctx)
    except InvalidRequest:
        return None
    return Candidate(SIMULATED_CHANGE, candidate)


def nothing_held(tried: list) -> bool:
    """No attempt so far held a single run. After the request and the object's own label, the
    candidates refine a plan that nearly holds (a firmer grip, the grip term, a slower
    execution); measured on the 60 pairs of each of draws 0-3 (OPTIMISED at -0.5, 3 runs), when
    neither of the two held a run, the remaining five made no plan hold every run in 125 such
    repairs, and held 6 runs more in all (draws 1 and 2; none on 0 and 3, draw 3 not used to
    choose the rule), while costing 5 of the 7 attempts (before the joint line was a candidate)."""
    return all(plan.validation.held_runs == 0 for _, plan, _ in tried)


def settle_decides(first: RegraspPlan, resolved: ResolvedRequest) -> bool:
    """Whether the settle, before the plan starts, already rules out every candidate.

    A run's settle depends on the grasp held now, the object as simulated (the named one, or with
    the opt-in resizing sized to the plan's two ends: planner/validate/gripped.py) and the run's perturbation, not on the
    waypoints in between. Every run lost there (the grasp held now does not hold by itself):
    no plan helps. Some run lost there, on an anchored request (every candidate ends at the
    target, so grips the same object): that run is lost by every candidate, and none can hold
    every run. Measured on the 60 pairs of draw 0: the 6 such repairs tried all 7 candidates
    and held no run more.
    """
    runs = first.validation.run_reports
    lost_in_settle = [run.failed_rule == "settle" for run in runs if not run.held]
    return bool(lost_in_settle) and (all(lost_in_settle) or (resolved.anchored and any(lost_in_settle)))


def repair(
    first: RegraspPlan,
    resolved: ResolvedRequest,
    ctx: HandContext,
    stop: StopSignal,
    plan_resolved: Callable[[ResolvedRequest], RegraspPlan],
) -> RegraspPlan:
    """``first``: the plan as requested, validated and not held by every run. ``plan_resolved``
    plans and validates a resolved request (plan.py). Returns the chosen plan with
    ``repair_attempts`` listing every attempt, the chosen one marked."""
    tried: list[tuple[str, RegraspPlan, ResolvedRequest]] = [("as requested", first, resolved)]
    first_s = max(first.plan_ms / 1e3, 1e-3)
    hopeless = settle_decides(first, resolved)
    queue = [] if hopeless else candidates(resolved, ctx)
    last_leading = max((i for i, c in enumerate(queue) if c.leading), default=-1)
    for i, (change, candidate, _) in enumerate(queue):
        left_s = stop.time_left_s()
        if left_s is not None and left_s < TIME_MARGIN * first_s:
            break
        stop.raise_if_stopped("repair")
        plan = plan_resolved(candidate)
        tried.append((change, plan, candidate))
        if plan.validation.success:
            break
        if i == last_leading and nothing_held(tried):
            break
    final = None if hopeless or any(plan.validation.success for _, plan, _ in tried) else last_resort(resolved, ctx)
    left_s = stop.time_left_s()
    if final is not None and (left_s is None or left_s >= TIME_MARGIN * first_s):
        stop.raise_if_stopped("repair")
        try:
            tried.append((final.change, plan_resolved(final.request), final.request))
        except DeadlineExceeded:
            # the search stops its iterations in time, but its validation may still run past the
            # deadline: the attempts so far are answered rather than lost with it
            pass
    best = max(range(len(tried)), key=lambda i: (tried[i][1].validation.held_runs, tried[i][1].validation.grip_margin_n, -i))
    attempts = tuple(_attempt(change, plan, r, chosen=i == best) for i, (change, plan, r) in enumerate(tried))
    chosen = tried[best][1]
    return replace(chosen, repair_attempts=attempts)
