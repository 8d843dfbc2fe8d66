"""The SQP's kinematic residuals at the interior postures, from residuals.py's graph: every
waypoint's rows and their Jacobian in one call of compiled C (CasADi's virtual machine without
a compiler, planner/compiled.py), every object shape's distances among them."""

from __future__ import annotations

import threading
import weakref

import casadi
import numpy as np

from planner.cache import LruCache
from planner.kinematics import DistanceQuery, HandKinematics
from planner.compiled import BufferedCall, Compiled, ThreadCalls, compiled_later
from planner.optimise.config import TERMS
from planner.optimise.path_problem import PathProblem
from planner.kinematics.distances import SHAPE_NONE, object_dimensions_m, object_kind, pose_vector
from planner.kinematics.symbolic import symbolic_kinematics
from planner.optimise.symbolic.residuals import PARAMETERS, StageLayout, stage_evaluation, stage_layout


def problem_stage_layout(problem: PathProblem, terms: DistanceQuery) -> StageLayout:
    """The StageLayout of a problem: its object's kind where it has one at every interior waypoint."""
    placed = [p is not None for p in problem.object_placements]
    if any(placed) and not all(placed):
        raise NotImplementedError("an object at some interior waypoints only")
    has_object = bool(placed) and all(placed)
    return stage_layout(terms, object_kind(terms) if has_object else SHAPE_NONE, problem.thumb_tip)


def term_weights(problem: PathProblem) -> np.ndarray:
    """The weights in TERMS order, the grip's 0 where the problem has no grip rows."""
    weights = np.array([getattr(problem.weights, t) for t in TERMS], dtype=np.float64)
    if not problem.uses_grip:
        weights[TERMS.index("grip")] = 0.0
    return weights


def stage_parameters(layout: StageLayout, problem: PathProblem, terms: DistanceQuery) -> dict[str, np.ndarray]:
    """residuals.PARAMETERS of a problem, a column per interior waypoint (or one for all)."""
    m, n_tips = problem.n_interior, layout.n_tips
    targets, mask = np.zeros((n_tips, m)), np.zeros(n_tips)
    for k, tip in enumerate(problem.aperture_tips):
        targets[tip] = problem.aperture_targets_mm[:, k]
        mask[tip] = 1.0
    grip_limits, grip_mask = np.zeros((n_tips, m)), np.zeros(n_tips)
    if layout.kind != SHAPE_NONE and problem.uses_grip:
        for owner, limits in zip(_grip_owners(layout, problem), problem.grip_limits_mm.T):
            grip_limits[owner], grip_mask[owner] = limits, 1.0
    has_object = layout.kind != SHAPE_NONE
    poses = np.stack([pose_vector(pl) for pl in problem.object_placements], axis=1) if m else np.zeros((12, 0))
    return {
        "targets_mm": targets,
        "mask": mask,
        "thresholds_mm": np.ascontiguousarray(problem.thresholds_mm[:, : layout.n_pairs].T),
        "pose": poses,
        "dimensions_m": object_dimensions_m(terms) if has_object else np.zeros(3),
        "grip_mm": grip_limits,
        "grip_mask": grip_mask,
        "root_weights": np.sqrt(term_weights(problem)),
    }


MAX_STAGES = 64  # hands x object kinds x a few pair sets, and their maps over a few step counts
_stages: LruCache[casadi.Function] = LruCache(MAX_STAGES)


def stage_handle(kinematics: HandKinematics, layout: StageLayout, n_seeds: int) -> Compiled:
    """One waypoint's stage_evaluation along ``n_seeds`` directions (the synergy's latent
    dimension) and its compiled library, built once per hand, layout and seed count (in the
    background; cached on disk)."""
    return _stages.get_or_build(
        (kinematics, layout, n_seeds), lambda: compiled_later(stage_evaluation(layout, symbolic_kinematics(kinematics), n_seeds))
    )


def stage_function(kinematics: HandKinematics, layout: StageLayout, n_seeds: int, wait: bool = False) -> casadi.Function:
    """The compiled library where it is loaded, else the graph in CasADi's virtual machine (the
    same values); ``wait``: for its build first."""
    handle = stage_handle(kinematics, layout, n_seeds)
    if wait:
        handle.wait()
    return handle.current


def mapped_stage(kinematics: HandKinematics, layout: StageLayout, n_seeds: int, m: int) -> casadi.Function:
    """stage_function over m waypoints (a loop in CasADi around the one compiled waypoint)."""
    current = stage_function(kinematics, layout, n_seeds)
    return _stages.get_or_build((kinematics, layout, n_seeds, m, id(current)), lambda: current.map(m))


def clear_cache() -> None:
    """Forget the built stage functions (tests switch the compiler off and on)."""
    _stages.clear()


_calls = ThreadCalls()  # per thread: a BufferedCall of each mapped stage


def _grip_owners(layout: StageLayout, problem: PathProblem) -> list[int]:
    """The fingertip of each of the problem's grip rows (its finger-object pairs are one finger's)."""
    n_ff = len(layout.finger_pairs)
    owners = []
    for row in problem.grip_masks if problem.grip_masks is not None else ():
        of_row = {layout.object_fingers[p - n_ff] for p in np.flatnonzero(row)}
        if len(of_row) != 1:
            raise ValueError("a grip row must name the finger-object pairs of one finger")
        owners.append(of_row.pop())
    return owners


class _Request:
    """What one problem's evaluations share: its layout, the stage's inputs and where the
    stage's rows go in the Residuals' layout."""

    def __init__(self, problem: PathProblem, terms: DistanceQuery) -> None:
        self.layout = problem_stage_layout(problem, terms)
        m = problem.n_interior
        parameters = stage_parameters(self.layout, problem, terms)
        self.inputs = [np.repeat(v[:, None], m, axis=1) if v.ndim == 1 else v for v in (parameters[name] for name in PARAMETERS)]
        blocks = self.layout.blocks()
        # The Residuals' kinematic rows per waypoint: the aperture tips, every pair of the query
        # (those of an object the layout leaves out stay 0), the grip fingers
        n_ap, n_pairs = len(problem.aperture_tips), terms.n_pairs
        self.n_kin = n_ap + n_pairs + problem.n_grip
        self.stage_rows = np.concatenate([
            blocks["aperture"][list(problem.aperture_tips)], blocks["collision"],
            blocks["grip"][np.array(_grip_owners(self.layout, problem), dtype=np.int64)],
        ])
        self.kinematic_rows = np.concatenate([
            np.arange(n_ap), n_ap + np.arange(self.layout.n_pairs), n_ap + n_pairs + np.arange(problem.n_grip)
        ])
        self.n_query_pairs = n_pairs
        self.complete = self.layout.n_pairs == n_pairs  # every pair of the query has its rows (an object's)
        self._handles: dict[int, Compiled] = {}
        self._bound = dict(enumerate(self.inputs, start=2))  # the stage's inputs after q and the seeds
        self._calls: dict[tuple[int, int, int], tuple[casadi.Function, BufferedCall]] = {}

    def call(self, kinematics: HandKinematics, n_seeds: int, m: int) -> BufferedCall:
        """This thread's buffered call of mapped_stage, its inputs bound to this problem's: found
        in one lookup by the problem's next evaluations on the thread (the thread's table of
        calls is keyed by the layout, whose hash alone is a microsecond). Made again once the
        library loads."""
        key = (threading.get_ident(), n_seeds, m)
        found = self._calls.get(key)
        handle = self._handles.get(n_seeds)
        if handle is None:
            handle = self._handles[n_seeds] = stage_handle(kinematics, self.layout, n_seeds)
        # read before the map is made from it: a library that loads in between is found at the next call
        current = handle.current
        if found is None or found[0] is not current:  # none yet, or the library has loaded since
            mapped = mapped_stage(kinematics, self.layout, n_seeds, m)
            found = self._calls[key] = (current, _calls.get((id(kinematics), self.layout, n_seeds, m), mapped))
        found[1].bind(self, self._bound)
        return found[1]


_requests: "weakref.WeakKeyDictionary[PathProblem, _Request]" = weakref.WeakKeyDictionary()
_requests_lock = threading.Lock()


def _request(problem: PathProblem, terms: DistanceQuery) -> _Request:
    with _requests_lock:
        found = _requests.get(problem)
    if found is None:
        found = _Request(problem, terms)
        with _requests_lock:
            _requests[problem] = found
    return found


# What _Request reads of a problem: a copy that shares these evaluates alike.
_STAGE_FIELDS = (
    "steps", "thumb_tip", "weights", "aperture_tips", "aperture_targets_mm", "all_object_placements",
    "thresholds_mm", "grip_masks", "grip_limits_mm",
)


def share_prepared(problem: PathProblem, copy: PathProblem) -> None:
    """Let ``copy`` (dataclasses.replace of ``problem`` in other fields than the stage reads: the
    bounds, scales and line that build_problem sets once the line is evaluated) evaluate with
    the inputs prepared for ``problem``, rather than preparing them again (0.12 ms a request)."""
    changed = [name for name in _STAGE_FIELDS if getattr(problem, name) is not getattr(copy, name)]
    if changed:
        raise ValueError(f"not the same stage: {', '.join(changed)} replaced")
    with _requests_lock:
        found = _requests.get(problem)
        if found is not None:
            _requests[copy] = found


def kinematic_residuals(
    problem: PathProblem, terms: DistanceQuery, positions_deg: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The weighted kinematic residuals at interior postures (m, n_motors), as problem.Residuals
    lays them out per waypoint: sqrt(w_ap) (D - D*) per opposing finger, sqrt(w_coll) max(0, d* - d)
    per pair of the query, sqrt(w_grip) max(0, d - limit) per holding finger; their derivatives
    along ``directions`` (m, n_motors, k) in the motors (the SQP's: dq/dz).

    Returns (residuals (m, n_kin), d residuals / dq directions (m, n_kin, k), distances_mm (m, n_pairs)).
    The distances are exact but for a box's or cylinder's pairs that no row reads, whose lower
    bounds (above 0) stand in (residuals._bounded_object_pairs).
    """
    q = np.asarray(positions_deg, dtype=np.float64)
    seeds = np.ascontiguousarray(directions, dtype=np.float64)
    m, n = q.shape
    k = seeds.shape[2]
    if seeds.shape[:2] != (m, n):
        raise ValueError(f"directions of shape {seeds.shape} for {m} postures of {n} motors")
    if m == 0:  # one step: no interior waypoint
        n_kin = len(problem.aperture_tips) + terms.n_pairs + problem.n_grip
        return np.zeros((0, n_kin)), np.zeros((0, n_kin, k)), np.zeros((0, terms.n_pairs))
    request = _request(problem, terms)
    layout = request.layout
    call = request.call(terms.kinematics, k, m)
    # seeds (k, n) per waypoint, mapped side by side: dq/dz's own memory (m, n, k), column-major
    rows, jacobian, distances = call(q.T, seeds.reshape(m * n, k).T)
    jacobian = jacobian.T.reshape(m, layout.n_rows, k)
    if request.complete:
        return rows.T[:, request.stage_rows], jacobian[:, request.stage_rows], distances.T
    residuals = np.zeros((m, request.n_kin))
    residuals[:, request.kinematic_rows] = rows.T[:, request.stage_rows]
    jacobians = np.zeros((m, request.n_kin, k))
    jacobians[:, request.kinematic_rows] = jacobian[:, request.stage_rows]
    all_distances = np.full((m, request.n_query_pairs), np.inf)  # no object: its pairs never come near
    all_distances[:, : layout.n_pairs] = distances.T
    return residuals, jacobians, all_distances
