"""coal behind casadi.Callback: the capsule-cylinder distances, which have no closed form worth
differentiating twice, with coal's gradient as their Jacobian."""

from __future__ import annotations

import casadi
import coal
import numpy as np
import pinocchio as pin

from planner.cache import LruCache
from planner.kinematics import DistanceQuery, HandKinematics
from planner.kinematics.query import forget_guesses
from planner.kinematics.distances import N_DIMENSIONS, SHAPE_CYLINDER

MAX_CACHED_POSTURES = 256  # coal results kept by the fallback callback (a few iterates' waypoints)


def object_query(kinematics: HandKinematics, kind: str, dimensions: np.ndarray, parts: tuple[str, ...]) -> DistanceQuery:
    """A query of the ``parts`` against a numerical shape alone (no finger pairs), shared through
    the hand's query cache: the finger-object pairs of the optimiser's query, in its order."""
    if kind != SHAPE_CYLINDER:
        raise NotImplementedError(kind)
    key = tuple(np.round(np.asarray(dimensions, dtype=np.float64), 12))
    radius, half_length = float(key[0]), float(key[1])
    return kinematics.distance_query((), ("symbolic", kind, key), lambda: coal.Cylinder(radius, 2.0 * half_length), parts)


class _CoalJacobian(casadi.Callback):
    """d distances / d (motors, pose, dimensions) of _CoalDistances: coal's gradients, zero for the pose."""

    def __init__(self, name: str, owner: "_CoalDistances", opts: dict) -> None:
        casadi.Callback.__init__(self)
        self._owner = owner
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 4

    def get_n_out(self) -> int:
        return 3

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return self._owner.get_sparsity_in(i) if i < 3 else casadi.Sparsity.dense(self._owner.n_pairs, 1)

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        n = self._owner.n_pairs
        if i == 0:
            return casadi.Sparsity.dense(n, self._owner.n_motors)
        return casadi.Sparsity(n, 12 if i == 1 else N_DIMENSIONS)  # the pose and the shape are parameters

    def eval(self, arg):
        _, gradient = self._owner.compute(arg[0], arg[1], arg[2])
        n = self._owner.n_pairs
        return [casadi.DM(gradient), casadi.DM(casadi.Sparsity(n, 12)), casadi.DM(casadi.Sparsity(n, N_DIMENSIONS))]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        # The distances' second derivatives are taken as zero: Gauss-Newton in this term only.
        inputs = [casadi.MX.sym(n, self.sparsity_in(i)) for i, n in enumerate(inames[:4])]
        inputs += [casadi.MX.sym(n, self.sparsity_out(k)) for k, n in enumerate(inames[4:])]
        outputs = [casadi.MX(casadi.Sparsity(self.sparsity_out(k).numel(), self.sparsity_in(i).numel()))
                   for k in range(3) for i in range(4)]
        return casadi.Function(name, inputs, outputs, inames, onames)


class _CoalDistances(casadi.Callback):
    """(motors_deg, object pose (12), dimensions (3)) -> the finger-object signed distances (mm) by coal.

    The fallback for shapes without an analytic distance. One DistanceQuery per object
    dimensions (QUERIES caches them); one pin.Data, so a solver using it runs in one thread.
    """

    def __init__(self, name: str, kinematics: HandKinematics, kind: str, object_parts: tuple[str, ...], n_pairs: int) -> None:
        casadi.Callback.__init__(self)
        self._kinematics, self._kind, self._parts = kinematics, kind, object_parts
        self.n_motors, self.n_pairs = kinematics.n_motors, n_pairs
        self._queries: dict[tuple, tuple[DistanceQuery, tuple]] = {}
        # Per waypoint: the NLP calls this once per waypoint for f, again for its gradient and
        # Hessian at the same x, so one entry per waypoint saves all but the first coal pass.
        self._values: LruCache[tuple[np.ndarray, np.ndarray]] = LruCache(MAX_CACHED_POSTURES)
        self._jacobian: _CoalJacobian | None = None
        self.evaluations = 0
        self.construct(name, {})

    def _query(self, dimensions: np.ndarray) -> tuple[DistanceQuery, tuple]:
        key = tuple(np.round(dimensions, 12))
        found = self._queries.get(key)
        if found is None:
            query = object_query(self._kinematics, self._kind, dimensions, self._parts)
            found = (query, query.scratch())
            self._queries[key] = found
        return found

    def compute(self, motors, pose, dimensions) -> tuple[np.ndarray, np.ndarray]:
        motors = np.asarray(motors, dtype=np.float64).ravel()
        pose = np.asarray(pose, dtype=np.float64).ravel()
        dimensions = np.asarray(dimensions, dtype=np.float64).ravel()
        key = motors.tobytes() + pose.tobytes() + dimensions.tobytes()

        def evaluate() -> tuple[np.ndarray, np.ndarray]:
            query, scratch = self._query(dimensions)
            forget_guesses(scratch[1])  # without it, noise that made IPOPT's line search fail
            placement = pin.SE3(pose[:9].reshape(3, 3, order="F"), pose[9:12])
            values = query.evaluate(
                motors[None], [placement], gradient_below_mm=np.full((1, query.n_pairs), np.inf), scratch=scratch, tips=()
            )
            self.evaluations += 1
            return values.distances_mm[0], values.distance_gradients_mm_per_deg[0]

        return self._values.get_or_build(key, evaluate)

    def get_n_in(self) -> int:
        return 3

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense((self.n_motors, 12, N_DIMENSIONS)[i], 1)

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense(self.n_pairs, 1)

    def eval(self, arg):
        distances, _ = self.compute(arg[0], arg[1], arg[2])
        return [casadi.DM(distances)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _CoalJacobian(name, self, opts)  # kept alive: CasADi holds a raw reference
        return self._jacobian
