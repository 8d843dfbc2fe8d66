"""Hand kinematics from the MJCF description: fingertips, Jacobians, geometry distances.

Pinocchio parses the same hand.xml that MuJoCo simulates, so the planner and the validator
cannot drift apart; coal (through Pinocchio's GeometryModel) measures distances between the
collision capsules. Every public quantity is in the palm frame, the frame of the fixed
top-level body, with motors in degrees, positions in metres unless a name says mm.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from planner.kinematics.query import PALM_PART, QUERIES, DistanceQuery
from planner.types import frozen_array

TIP_SUFFIX = "_tip"


# eq=False: the generated __eq__/__hash__ would compare numpy arrays, which has no truth value.
@dataclass(frozen=True, eq=False)
class Coupling:
    """Affine map from motor angles to chain-joint angles, both in degrees.

    joints_deg = offset_deg + matrix @ motors_deg; matrix is (n_joints, n_motors), deg per deg.
    """

    joint_names: tuple[str, ...]  # chain joints, order of rows
    matrix: np.ndarray  # (n_joints, n_motors), deg per deg
    offset_deg: np.ndarray  # (n_joints,)
    motor_names: tuple[str, ...] = ()  # order of columns; empty when not known

    def __post_init__(self) -> None:
        matrix = frozen_array(self.matrix)
        offset = frozen_array(self.offset_deg)
        n_joints = len(self.joint_names)
        if matrix.ndim != 2 or matrix.shape[0] != n_joints:
            raise ValueError(f"matrix: expected shape ({n_joints}, n_motors), got {matrix.shape}")
        if offset.shape != (n_joints,):
            raise ValueError(f"offset_deg: expected shape ({n_joints},), got {offset.shape}")
        if self.motor_names and len(self.motor_names) != matrix.shape[1]:
            raise ValueError(
                f"motor_names: {len(self.motor_names)} names for {matrix.shape[1]} matrix columns"
            )
        if len(set(self.joint_names)) != n_joints:
            raise ValueError(f"joint_names: duplicates in {self.joint_names}")
        # Frozen: set through object.__setattr__ once, so the stored arrays are private copies.
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "motor_names", tuple(self.motor_names))
        object.__setattr__(self, "matrix", matrix)
        object.__setattr__(self, "offset_deg", offset)

    @property
    def n_motors(self) -> int:
        return self.matrix.shape[1]

    @property
    def n_joints(self) -> int:
        return self.matrix.shape[0]

    def joints_deg(self, motors_deg: npt.ArrayLike) -> np.ndarray:
        """Chain-joint angles, degrees: shape (n_joints,) for (n_motors,), (batch, n_joints) for (batch, n_motors)."""
        motors = _motors_array(motors_deg, self.n_motors)
        return self.offset_deg + motors @ self.matrix.T

    @classmethod
    def from_toml(cls, hand_toml: dict) -> "Coupling":
        """From a parsed hand.toml: [[motors]] gives the columns, [[joints]] the rows."""
        motor_names = tuple(str(m["name"]) for m in hand_toml.get("motors", ()))
        joints = hand_toml.get("joints")
        if not joints:
            raise ValueError("joints: hand.toml has no [[joints]] table")
        n_motors = len(motor_names) if motor_names else len(joints[0]["coeffs"])
        rows = []
        for i, joint in enumerate(joints):
            coeffs = [float(c) for c in joint["coeffs"]]
            if len(coeffs) != n_motors:
                raise ValueError(
                    f"joints[{i}] ({joint.get('name')}).coeffs: expected {n_motors} entries "
                    f"(one per motor), got {len(coeffs)}"
                )
            rows.append(coeffs)
        return cls(
            joint_names=tuple(str(j["name"]) for j in joints),
            matrix=np.array(rows),
            offset_deg=np.array([float(j.get("offset_deg", 0.0)) for j in joints]),
            motor_names=motor_names,
        )


def _motors_array(motors_deg: npt.ArrayLike, n_motors: int) -> np.ndarray:
    motors = np.asarray(motors_deg, dtype=np.float64)
    if motors.ndim not in (1, 2) or motors.shape[-1] != n_motors:
        raise ValueError(
            f"motors_deg: expected shape ({n_motors},) or (batch, {n_motors}), got {motors.shape}"
        )
    return motors


def _placement(placement: pin.SE3 | npt.ArrayLike) -> pin.SE3:
    """An SE3 from an SE3, a (4, 4) homogeneous matrix or a (3,) position (no rotation), metres."""
    if isinstance(placement, pin.SE3):
        return placement
    array = np.asarray(placement, dtype=np.float64)
    if array.shape == (3,):
        return pin.SE3(np.eye(3), array)
    if array.shape == (4, 4):
        return pin.SE3(array)
    raise ValueError(f"placement: expected a pin.SE3, a (4, 4) matrix or a (3,) position, got {array.shape}")


class HandKinematics:
    """One Pinocchio model per hand, loaded once; a fresh pin.Data per call so concurrent requests are safe.

    Nothing here mutates the model or the geometry model after __init__, so one instance can be
    shared by threads; the per-call pin.Data / pin.GeometryData hold all scratch state.
    """

    def __init__(self, mjcf_path: Path, coupling: Coupling, fingertip_frames: Sequence[str]) -> None:
        path = str(mjcf_path)
        # The hand file alone: Pinocchio's MJCF parser reads only the first top-level body.
        self._model = pin.buildModelFromMJCF(path)
        self._collision_model = pin.buildGeomFromMJCF(self._model, path, pin.GeometryType.COLLISION)
        self.coupling = coupling
        self.n_motors = coupling.n_motors

        self._q_neutral = pin.neutral(self._model)
        self._q_per_motor_rad, self._v_per_motor_rad, self._q_offset_rad = self._map_joints(coupling)

        frames = tuple(fingertip_frames)
        missing = [f for f in frames if not self._model.existFrame(f)]
        if missing:
            raise ValueError(
                f"fingertips.frames: {missing} not in {mjcf_path}; frames there: "
                f"{', '.join(f.name for f in self._model.frames if f.type == pin.FrameType.OP_FRAME)}"
            )
        self.fingertip_frames = frames
        self.fingertip_names = tuple(f.removesuffix(TIP_SUFFIX) for f in frames)
        self._tip_ids = tuple(self._model.getFrameId(f) for f in frames)

        self._geom_parts = self._geometry_parts()
        self.parts = tuple(sorted(set(self._geom_parts), key=self._part_order))
        self._tips = DistanceQuery(self)  # no pairs: fingertips and their Jacobians only
        # The tips query's pin.Data, one per thread: building one costs about 0.2 ms, more than
        # the forward kinematics of a plan, and the kinematics overwrite every field they read.
        self._tips_scratch = threading.local()

    # --- construction helpers -------------------------------------------------------------

    def _map_joints(self, coupling: Coupling) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q = q_offset + Q @ motors_deg, with rows placed BY JOINT NAME.

        MJCF and URDF (and future hands) order joints differently, so the coupling's row order
        must never be taken to be Pinocchio's q order.
        """
        model = self._model
        q_per_motor = np.zeros((model.nq, coupling.n_motors))
        v_per_motor = np.zeros((model.nv, coupling.n_motors))
        q_offset = self._q_neutral.copy()
        covered = set()
        for row, name in enumerate(coupling.joint_names):
            if not model.existJointName(name):
                raise ValueError(
                    f"joints.{name}: no such joint in the MJCF; joints there: "
                    f"{', '.join(model.names[1:])}"
                )
            joint = model.joints[model.getJointId(name)]
            if joint.nq != 1 or joint.nv != 1:
                raise ValueError(f"joints.{name}: only 1-dof (hinge) joints can be coupled, got nq={joint.nq}")
            q_per_motor[joint.idx_q] = np.deg2rad(coupling.matrix[row])
            v_per_motor[joint.idx_v] = np.deg2rad(coupling.matrix[row])
            q_offset[joint.idx_q] += np.deg2rad(coupling.offset_deg[row])
            covered.add(name)
        uncoupled = [n for n in model.names[1:] if n not in covered]
        if uncoupled:
            # A joint no motor drives would sit at 0 silently: the toml and the MJCF disagree.
            raise ValueError(f"joints: the MJCF joints {uncoupled} are missing from the coupling")
        return frozen_array(q_per_motor), frozen_array(v_per_motor), frozen_array(q_offset)

    def _geometry_parts(self) -> tuple[str, ...]:
        """Name the part each collision geometry belongs to.

        A finger is the chain below one child joint of the universe; it takes the name of the
        fingertip frame on that chain (thumb, index, ...). Geometry on the universe is the palm.
        Distances between geometries of one part are meaningless (neighbours share a joint).
        """
        model = self._model
        chain_name = {}
        for tip_name, fid in zip(self.fingertip_names, self._tip_ids):
            chain_name[self._chain_root(model.frames[fid].parentJoint)] = tip_name
        parts = []
        for geom in self._collision_model.geometryObjects:
            if geom.parentJoint == 0:
                parts.append(PALM_PART)
            else:
                root = self._chain_root(geom.parentJoint)
                parts.append(chain_name.get(root, model.names[root]))
        return tuple(parts)

    def _chain_root(self, joint_id: int) -> int:
        # supports[j] lists the joints from the universe (0) down to j.
        return int(self._model.supports[joint_id][1]) if joint_id != 0 else 0

    def _part_order(self, part: str) -> tuple[int, str]:
        order = (PALM_PART, *self.fingertip_names)
        return (order.index(part), part) if part in order else (len(order), part)

    def _part_key(self, part_a: str, part_b: str) -> tuple[str, str]:
        return tuple(sorted((part_a, part_b), key=self._part_order))  # type: ignore[return-value]

    # --- read-only views for other modules (the optimiser's symbolic models) ----------------

    @property
    def geometry_parts(self) -> tuple[str, ...]:
        """The part ("palm" or a fingertip name) of each collision geometry, in geometry order."""
        return self._geom_parts

    @property
    def model(self) -> pin.Model:
        """The Pinocchio model; do not modify it (it is shared across requests)."""
        return self._model

    @property
    def collision_model(self) -> pin.GeometryModel:
        """The collision geometry (coal shapes from the MJCF); shared, do not modify."""
        return self._collision_model

    @property
    def q_per_motor_rad_per_deg(self) -> np.ndarray:
        """(nq, n_motors): d q / d motor; with q_offset_rad, q = q_offset_rad + this @ motors_deg."""
        return self._q_per_motor_rad

    @property
    def q_offset_rad(self) -> np.ndarray:
        """(nq,): the configuration at all motors 0 deg."""
        return self._q_offset_rad

    # --- kinematics ---------------------------------------------------------------------------

    def configuration(self, motors_deg: npt.ArrayLike) -> np.ndarray:
        """Pinocchio q, radians: (nq,) for (n_motors,) motors, (batch, nq) for (batch, n_motors)."""
        motors = _motors_array(motors_deg, self.n_motors)
        return self._q_offset_rad + motors @ self._q_per_motor_rad.T

    def _tip_scratch(self) -> tuple[pin.Data, pin.GeometryData]:
        scratch = getattr(self._tips_scratch, "value", None)
        if scratch is None:
            scratch = self._tips.scratch()
            self._tips_scratch.value = scratch
        return scratch

    def fingertip_positions_m(self, motors_deg: npt.ArrayLike) -> np.ndarray:
        """Fingertip positions in the palm frame, metres: (n_tips, 3), or (batch, n_tips, 3) for a batch."""
        motors = _motors_array(motors_deg, self.n_motors)
        tips = self._tips.evaluate(motors, distances=False, tip_jacobians=False, scratch=self._tip_scratch()).tips_m
        return tips[0] if motors.ndim == 1 else tips

    def fingertip_jacobians_m_per_deg(self, motors_deg: npt.ArrayLike) -> np.ndarray:
        """d tip position / d motor, metres per degree: (n_tips, 3, n_motors), or (batch, n_tips, 3, n_motors).

        The linear part of Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian is the derivative of the
        frame origin expressed in the palm (world) frame; the chain rule through the coupling
        turns joint velocities (rad) into motor degrees.
        """
        motors = _motors_array(motors_deg, self.n_motors)
        jacobians = self._tips.evaluate(motors, distances=False, scratch=self._tip_scratch()).tip_jacobians_m_per_deg
        return jacobians[0] if motors.ndim == 1 else jacobians

    def _tip_index(self, tip: str, argument: str) -> int:
        try:
            return self.fingertip_names.index(tip)
        except ValueError:
            raise ValueError(
                f"{argument}: unknown fingertip {tip!r}; valid: {', '.join(self.fingertip_names)}"
            ) from None

    def fingertip_distance_mm(
        self, motors_deg: npt.ArrayLike, tip_a: str, tip_b: str
    ) -> float:
        """Euclidean distance between two fingertip sites (capsule end centres), mm."""
        a, b = self._tip_index(tip_a, "tip_a"), self._tip_index(tip_b, "tip_b")
        tips = self.fingertip_positions_m(_single(motors_deg, self.n_motors))
        return float(np.linalg.norm(tips[a] - tips[b]) * 1000.0)

    def fingertip_distance_gradient_mm_per_deg(
        self, motors_deg: npt.ArrayLike, tip_a: str, tip_b: str
    ) -> np.ndarray:
        """d fingertip_distance_mm / d motor, mm per degree, shape (n_motors,).

        The distance is not differentiable where the tips coincide; there the zero vector (a
        subgradient) is returned.
        """
        a, b = self._tip_index(tip_a, "tip_a"), self._tip_index(tip_b, "tip_b")
        motors = _single(motors_deg, self.n_motors)
        tips = self.fingertip_positions_m(motors)
        jacobians = self.fingertip_jacobians_m_per_deg(motors)
        difference_m = tips[a] - tips[b]
        distance_m = float(np.linalg.norm(difference_m))
        if distance_m == 0.0:
            return np.zeros(self.n_motors)
        return 1000.0 * (difference_m / distance_m) @ (jacobians[a] - jacobians[b])

    # --- geometry distances (coal) ------------------------------------------------------------

    def _check_parts(self, parts: Iterable[str], argument: str) -> None:
        unknown = [p for p in parts if p not in self.parts]
        if unknown:
            raise ValueError(f"{argument}: unknown parts {unknown}; valid: {', '.join(self.parts)}")

    def distance_query(
        self,
        finger_pairs: Sequence[tuple[str, str]] | None = None,
        obj_shape_key: tuple | None = None,
        make_shape=None,
        object_parts: Sequence[str] | None = None,
    ) -> DistanceQuery:
        """The shared (cached) batched query for these part pairs (default: every pair of fingers),
        and an object shape when obj_shape_key names one (make_shape() builds its coal geometry),
        measured against object_parts (default: the fingers)."""
        pairs = tuple(itertools.combinations(self.fingertip_names, 2)) if finger_pairs is None else tuple(finger_pairs)
        return QUERIES.get(self, pairs, obj_shape_key, make_shape, object_parts)

    def geometry_distances_mm(
        self, motors_deg: npt.ArrayLike, pairs: Sequence[tuple[str, str]] | None = None
    ) -> dict[tuple[str, str], float]:
        """Minimum signed distance between the collision geometry of each pair of parts, mm.

        parts are "palm" and the fingertip names; pairs defaults to every pair of different
        fingers (the palm box encloses the finger bases, so palm pairs always overlap). Negative
        values are penetration depths, as coal reports them for these primitive shapes. Keys are
        the pairs as given (default: in fingertip order).
        """
        if pairs is None:
            pairs = list(itertools.combinations(self.fingertip_names, 2))
        if not pairs:
            raise ValueError("pairs: empty; give (part, part) tuples or None for every finger pair")
        for pair in pairs:
            self._check_parts(pair, "pairs")
            if pair[0] == pair[1]:
                # Links of one part share joints and overlap by construction.
                raise ValueError(f"pairs: {pair} names one part twice; distances are between parts")
        query = self.distance_query(tuple(self._part_key(a, b) for a, b in pairs))
        values = query.evaluate(_single(motors_deg, self.n_motors), tips=(), tip_jacobians=False)
        least = query.min_by_label_mm(values.distances_mm)
        return {(a, b): float(least[self._part_key(a, b)][0]) for a, b in pairs}

    def min_geometry_distance_mm(
        self, motors_deg: npt.ArrayLike, pairs: Sequence[tuple[str, str]] | None = None
    ) -> float:
        """The smallest of geometry_distances_mm: e.g. the closest approach of any two fingers, mm."""
        return min(self.geometry_distances_mm(motors_deg, pairs).values())

    def distances_to_shape_mm(
        self,
        motors_deg: npt.ArrayLike,
        shape: coal.CollisionGeometry,
        placement_palm: pin.SE3 | npt.ArrayLike,
        parts: Sequence[str] | None = None,
    ) -> dict[str, float]:
        """Minimum signed distance from each part's geometry to an extra coal shape, mm.

        shape is any coal geometry (coal.Sphere(radius_m), coal.Cylinder(radius_m, length_m)
        along its z, coal.Box(x_m, y_m, z_m) full sides); placement_palm is its pose in the palm
        frame (pin.SE3, (4, 4) matrix, or (3,) position in metres). parts defaults to the fingers.
        Negative = penetration depth. Builds a one-off query; batched callers with a known
        object use ``distance_query`` (cached per shape) instead.
        """
        parts = tuple(self.fingertip_names if parts is None else parts)
        self._check_parts(parts, "parts")
        query = DistanceQuery(self, (), shape, object_parts=parts)
        values = query.evaluate(_single(motors_deg, self.n_motors), [_placement(placement_palm)], tips=(), tip_jacobians=False)
        least = query.min_by_label_mm(values.distances_mm)
        return {part: float(least[(part, "object")][0]) for part in parts}

    def min_distance_to_shape_mm(
        self,
        motors_deg: npt.ArrayLike,
        shape: coal.CollisionGeometry,
        placement_palm: pin.SE3 | npt.ArrayLike,
        parts: Sequence[str] | None = None,
    ) -> float:
        """The smallest of distances_to_shape_mm: how far the hand (fingers by default) is from the shape, mm."""
        return min(self.distances_to_shape_mm(motors_deg, shape, placement_palm, parts).values())


def _single(motors_deg: npt.ArrayLike, n_motors: int) -> np.ndarray:
    motors = _motors_array(motors_deg, n_motors)
    if motors.ndim != 1:
        raise ValueError(f"motors_deg: expected one posture of shape ({n_motors},), got {motors.shape}")
    return motors
