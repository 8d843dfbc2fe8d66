"""optimise_path: the pure entry point the service's OPTIMISED planner calls."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from planner.errors import InvalidRequest
from planner.hands import Hand
from planner.kinematics import DistanceQuery
from planner.kinematics.grasp_placement import place_object
from planner.kinematics.placement import object_shape, shape_key
from planner.compiled import Compiled
from planner.optimise.config import OptimisedPath, OptimiserSettings
from planner.optimise.decoder import DecoderFunctions, decoder_functions
from planner.optimise.problem import Iterate, PathProblem, build_problem, min_distances_mm
from planner.optimise.symbolic import SolverChoice, solve_symbolic
from planner.kinematics.distances import object_kind
from planner.optimise.symbolic.evaluation import stage_handle
from planner.optimise.symbolic.residuals import stage_layout
from planner.optimise.sqp import solve_sqp
from planner.synergy.exported import ExportedCVAE
from planner.types import ObjectConfig, OptimiserWeights, SolverReport, frozen_array


def kinematic_terms(hand: Hand, settings: OptimiserSettings, obj: ObjectConfig | None) -> DistanceQuery:
    """The hand's shared distance query for the optimiser's finger pairs and the object's shape."""
    has_shape = obj is not None and bool(obj.geometry_mm)
    return hand.kinematics.distance_query(
        settings.for_hand(hand).finger_pairs,
        shape_key(obj) if has_shape else None,
        (lambda: object_shape(obj)[0]) if has_shape else None,
    )


def object_placer(hand: Hand, obj: ObjectConfig):
    """The object's shape pose for an end posture: the validator's placement (grasp_placement.py)."""
    return lambda posture_deg: place_object(
        hand.kinematics, hand.fingers.thumb, obj, posture_deg, hand.preshape_deg(posture_deg)
    ).shape_pose(obj)


def start_compiling(hand: Hand, latent_dims: Iterable[int], settings: OptimiserSettings = OptimiserSettings()) -> list[Compiled]:
    """Start building the compiled stage of every object kind the hand's configurations have (and
    of no object), for the served synergies' latent dimensions (the stage's derivatives are along
    dq/dz), in the background: a server calls this at start-up, so that its first request of
    each kind finds the library (on a fresh machine; later starts load them from the cache)."""
    settings = settings.for_hand(hand)
    thumb = hand.kinematics.fingertip_names.index(settings.thumb)
    handles: dict[tuple[str, int], Compiled] = {}
    seed_counts = sorted(set(latent_dims))
    for obj in (None, *hand.configurations.values()):
        terms = kinematic_terms(hand, settings, obj)
        kind = object_kind(terms)
        for n_seeds in seed_counts:
            if (kind, n_seeds) not in handles:
                handles[kind, n_seeds] = stage_handle(hand.kinematics, stage_layout(terms, kind, thumb), n_seeds)
    return list(handles.values())


def _vector(values: npt.ArrayLike, size: int, field: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (size,):
        raise InvalidRequest(field, f"expected {size} values, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidRequest(field, "non-finite value")
    return array


def optimise_path(
    hand: Hand,
    synergy: ExportedCVAE,
    obj: ObjectConfig | None,
    initial_deg: npt.ArrayLike,
    target_deg: npt.ArrayLike,
    encode_condition: npt.ArrayLike,
    decode_condition: npt.ArrayLike,
    steps: int,
    weights: OptimiserWeights = OptimiserWeights(),
    settings: OptimiserSettings = OptimiserSettings(),
    initial_grasp_type: str | None = None,
    target_grasp_type: str | None = None,
    should_stop: Callable[[], bool] | None = None,
    anchored: bool = True,
    time_left_s: Callable[[], float | None] | None = None,
) -> OptimisedPath:
    """Latent waypoints z_1..z_{N-1} optimised from the straight line (Algorithm 1).

    anchored: the plan starts at initial_deg and ends at target_deg, the firmness of the decode
    condition fading in and out (planner/anchor.py); False: the decoded ends, as paper 000.

    The result is never worse than the straight line on the objective of planner/optimise/
    problem.py: only decreasing steps are accepted, and a failed or non-improving solve returns
    the straight line with fell_back_to_linear = True. Deterministic for the same inputs.
    should_stop is polled once per iteration; when it returns True the best iterate so far is
    returned with status "cancelled". time_left_s (seconds to the caller's deadline, or None)
    bounds each of the SQP's QP solves.
    """
    started = time.perf_counter()
    weights = weights.validated("weights")
    settings = settings.for_hand(hand).validated("settings")
    if steps < 1:
        raise InvalidRequest("steps", f"must be >= 1, got {steps}")
    initial = _vector(initial_deg, hand.n_motors, "initial")
    target = _vector(target_deg, hand.n_motors, "target")
    encode_c = _vector(encode_condition, synergy.condition_dim, "encode_condition")
    decode_c = _vector(decode_condition, synergy.condition_dim, "decode_condition")

    functions = decoder_functions(synergy)
    terms = kinematic_terms(hand, settings, obj)
    z_first = synergy.encode(initial, encode_c)
    z_last = synergy.encode(target, encode_c)
    with terms.borrowed_scratch() as scratch:  # per request: pin.Data and GeometryData are not shared between threads
        problem = build_problem(
            terms, functions, obj, z_first, z_last, decode_c, steps, weights, settings,
            hand.lower_deg, hand.upper_deg, initial_grasp_type, target_grasp_type, scratch,
            anchor_deg=(initial, target) if anchored else None,
            plain_condition=encode_c if anchored and synergy.conditional else None,
            object_placer=object_placer(hand, obj) if obj is not None and obj.geometry_mm else None,
        )
        solved = _solve(problem, functions, terms, settings, should_stop, time_left_s)
        chosen, status, fell_back, message = _chosen(solved, settings)
        min_object, min_finger = min_distances_mm(problem, terms, chosen.positions_deg, scratch, chosen)
    report = SolverReport(
        method=settings.solver,
        status=status,
        iterations=solved.iterations,
        converged=solved.converged,
        fell_back_to_linear=fell_back,
        cost_before=dict(solved.start.costs),
        cost_after=dict(chosen.costs),
        solve_ms=(time.perf_counter() - started) * 1e3,
        min_finger_object_distance_mm=min_object,
        min_finger_finger_distance_mm=min_finger,
        accepted_steps=int(solved.extras.get("accepted_steps", 0)),
        message=message,
    )
    return OptimisedPath(
        latent=frozen_array(problem.full_latent(chosen.latent)),
        positions_deg=frozen_array(chosen.positions_deg),
        report=report,
        extras=solved.extras,
    )


class _Solved(NamedTuple):
    start: Iterate  # the straight line
    best: Iterate
    iterations: int
    status: str
    converged: bool
    failed: bool  # the solver failed (OSQP's QP, or IPOPT without success), not cancelled
    message: str
    extras: dict  # the solver's own figures for the bench (accepted steps, QP / IPOPT / build ms)


def _solve(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    settings: OptimiserSettings,
    should_stop: Callable[[], bool] | None,
    time_left_s: Callable[[], float | None] | None,
) -> _Solved:
    """The problem solved by the settings' solver: the SQP over OSQP, or IPOPT on the symbolic NLP."""
    if settings.solver == "osqp":
        sqp = solve_sqp(problem, functions, terms, settings, should_stop, time_left_s)
        return _Solved(
            sqp.start, sqp.best, sqp.iterations, sqp.status, sqp.converged, sqp.status == "failed", sqp.message,
            dict(accepted_steps=sqp.accepted_steps, qp_ms=sqp.qp_s * 1e3),
        )
    # the symbolic NLP (planner/optimise/symbolic/), built once per structure and cached
    choice = SolverChoice("ipopt", max_iterations=settings.ipopt_max_iterations, tolerance=settings.ipopt_tolerance)
    ipopt = solve_symbolic(problem, functions, terms, choice, settings, should_stop)
    status = "cancelled" if ipopt.cancelled else ("converged" if ipopt.success else "failed")
    return _Solved(
        ipopt.start, ipopt.best, ipopt.iterations, status, ipopt.success, not ipopt.success and not ipopt.cancelled,
        f"IPOPT {ipopt.status}", dict(ipopt_ms=ipopt.solve_ms, build_ms=ipopt.build_ms),
    )


def _chosen(solved: _Solved, settings: OptimiserSettings) -> tuple[Iterate, str, bool, str]:
    """The plan's iterate, its status, whether that is the straight line, and the message: never
    worse than the line on the objective."""
    status, message = solved.status, solved.message
    improved = solved.best.costs["total"] < solved.start.costs["total"]
    if solved.failed and not improved:
        return solved.start, status, True, _fell_back(message)
    if not improved or (settings.solver == "ipopt" and solved.failed):
        # IPOPT's point after a failure is not a trusted optimum; nor is any non-improvement.
        if status not in ("failed", "cancelled"):
            status = "no_improvement"
        return solved.start, status, True, _fell_back(message)
    return solved.best, status, False, message


def _fell_back(message: str) -> str:
    return (message + "; " if message else "") + "returned the straight line"
