"""Load a hand folder from robots/: motors, limits, coupling, objects, kinematic model.

A hand is data. Adding one means adding robots/<name>/ with hand.toml, objects.toml and the
MJCF description named there; nothing in the planner names a hand.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner.errors import InvalidRequest
from planner.types import Material, Motor, ObjectConfig

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_ROBOTS_DIR = REPO_ROOT / "robots"
DEFAULT_MODELS_DIR = REPO_ROOT / "models"
MOTOR_ROLES = ("flexion", "abduction", "opposition")
# The pre-shape (planner/validate/protocol.py) opens this role and keeps every other as commanded.
OPENED_IN_PRESHAPE = "flexion"
TIP_SUFFIX = "_tip"  # a fingertip frame names its finger by the part before it, as in planner.kinematics


@dataclass(frozen=True)
class FingerRoles:
    """What each finger does (hand.toml [fingers]); every name is a fingertip name."""

    names: tuple[str, ...]  # every finger, in [fingertips] frames order
    tip_sites: tuple[str, ...]  # the fingertip site (frame) of each finger, same order
    thumb: str
    opposing_default: tuple[str, ...]  # opposed by the thumb unless a grasp type says otherwise
    collision_pairs: tuple[tuple[str, str], ...]  # the optimiser's finger-finger pairs

    @property
    def others(self) -> tuple[str, ...]:
        """Every finger but the thumb, in fingertip order."""
        return tuple(n for n in self.names if n != self.thumb)

    def tip_site(self, finger: str) -> str:
        return self.tip_sites[self.names.index(finger)]


@dataclass(frozen=True)
class Hand:
    name: str
    description: str
    folder: Path
    mjcf_path: Path
    motors: tuple[Motor, ...]
    limit_tolerance_deg: float
    grasp_types: dict[int, str]  # data-set id -> name
    configurations: dict[int, ObjectConfig]
    shapes: tuple[str, ...]  # order of the one-hot
    size_label_range: tuple[float, float]
    default_size_offset: float
    hand_toml: dict
    fingers: FingerRoles

    @property
    def n_motors(self) -> int:
        return len(self.motors)

    @property
    def motor_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.motors)

    @property
    def preshape_kept_motors(self) -> tuple[int, ...]:
        """Motors (indices, motor order) the validator's pre-shape keeps as commanded."""
        return tuple(k for k, m in enumerate(self.motors) if m.role != OPENED_IN_PRESHAPE)

    def preshape_deg(self, posture_deg: npt.ArrayLike) -> np.ndarray:
        """Where closing onto an object in ``posture_deg`` starts: every flexion motor at its lower
        limit (open), the others (abduction, opposition) as in the posture. Closing from the fully
        open hand instead swings the thumb's opposition across the object's side: for many recorded
        iCub pinches the thumb-index gap then never exceeds the object (64 mm ball: 53-55 mm all
        the way), so the object could not be put between them at all."""
        preshape = self.lower_deg.copy()
        kept = list(self.preshape_kept_motors)
        preshape[kept] = np.asarray(posture_deg, dtype=np.float64)[kept]
        return preshape

    @cached_property
    def lower_deg(self) -> np.ndarray:
        """The motors' lower limits (read-only: every check and plan reads them)."""
        return _read_only(np.array([m.min_deg for m in self.motors], dtype=np.float64))

    @cached_property
    def upper_deg(self) -> np.ndarray:
        """The motors' upper limits (read-only)."""
        return _read_only(np.array([m.max_deg for m in self.motors], dtype=np.float64))

    @property
    def training_configuration_ids(self) -> tuple[int, ...]:
        return tuple(i for i, c in self.configurations.items() if c.in_training)

    @cached_property
    def coupling(self):  # -> planner.kinematics.Coupling
        """Motors to chain joints (hand.toml [[motors]] and [[joints]]), built once per hand."""
        from planner.kinematics import Coupling  # with Pinocchio: not every user of a Hand needs it

        return Coupling.from_toml(self.hand_toml)

    @cached_property
    def kinematics(self):  # -> planner.kinematics.HandKinematics
        # Loaded on first use (once per hand): Pinocchio parsing costs tens of ms and not
        # every user of a Hand (the data loader, the trainer) needs it.
        from planner.kinematics import HandKinematics

        return HandKinematics(self.mjcf_path, self.coupling, self.hand_toml["fingertips"]["frames"])

    @cached_property
    def materials(self) -> dict[str, Material]:
        """The object materials by name (materials.toml; none when the folder has no such file)."""
        path = self.folder / "materials.toml"
        return load_materials(path) if path.is_file() else {}

    def limit_excess_deg(self, positions_deg: npt.ArrayLike) -> np.ndarray:
        """How far each motor is past this hand's limits (0 inside), same shape as the input."""
        return limit_excess_deg(positions_deg, self.lower_deg, self.upper_deg)

    def grasp_type_id(self, name: str, field: str) -> int:
        for type_id, type_name in self.grasp_types.items():
            if type_name == name:
                return type_id
        raise InvalidRequest(
            field, f"unknown grasp type {name!r}; valid: {', '.join(self.grasp_types.values())}"
        )

    def configuration(self, configuration_id: int, field: str) -> ObjectConfig:
        try:
            return self.configurations[configuration_id]
        except KeyError:
            raise InvalidRequest(
                field,
                f"unknown configuration id {configuration_id}; valid: "
                f"{min(self.configurations)}..{max(self.configurations)}",
            ) from None


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def limit_excess_deg(positions_deg: npt.ArrayLike, lower_deg: npt.ArrayLike, upper_deg: npt.ArrayLike) -> np.ndarray:
    """How far each motor angle is below ``lower_deg`` or above ``upper_deg`` (0 inside), degrees,
    same shape as ``positions_deg`` (the bounds broadcast along its last axis, the motors). The one
    definition, for the plan metrics and request checks (Hand.limit_excess_deg) and the optimiser's
    widened bounds alike."""
    q = np.asarray(positions_deg, dtype=np.float64)
    return np.maximum(0.0, np.maximum(np.asarray(lower_deg) - q, q - np.asarray(upper_deg)))


def load_materials(path: Path) -> dict[str, Material]:
    """Materials by name from a hand folder's materials.toml."""
    with open(path, "rb") as f:
        table = tomllib.load(f)
    return {
        name: Material(
            float(v["density_kg_m3"]),
            float(v["friction"]),
            float(v["torsional_friction_m"]),
            float(v["rolling_friction_m"]),
        )
        for name, v in table.items()
    }


def available_hands(robots_dir: Path = DEFAULT_ROBOTS_DIR) -> tuple[str, ...]:
    return tuple(sorted(p.parent.name for p in robots_dir.glob("*/hand.toml")))


def motors_from_toml(hand_toml: dict) -> tuple[Motor, ...]:
    """hand.toml [[motors]]; ValueError naming the key of a missing or unknown role."""
    motors = []
    for k, m in enumerate(hand_toml["motors"]):
        role = m.get("role")
        if role not in MOTOR_ROLES:
            raise ValueError(
                f"hand.toml motors[{k}].role ({m.get('name', '?')}): "
                f"{'missing' if role is None else f'unknown role {role!r}'}; valid: {', '.join(MOTOR_ROLES)}"
            )
        motors.append(Motor(m["name"], float(m["min_deg"]), float(m["max_deg"]), role))
    return tuple(motors)


def fingers_from_toml(hand_toml: dict) -> FingerRoles:
    """hand.toml [fingers] against [fingertips]; ValueError naming the key of a missing or unknown finger."""
    tip_sites = tuple(str(f) for f in hand_toml["fingertips"]["frames"])
    names = tuple(f.removesuffix(TIP_SUFFIX) for f in tip_sites)
    table = hand_toml.get("fingers")
    if not isinstance(table, dict):
        raise ValueError("hand.toml [fingers]: missing (thumb, opposing_default, collision_pairs)")

    def finger(value: object, key: str) -> str:
        if value not in names:
            raise ValueError(f"hand.toml fingers.{key}: unknown finger {value!r}; valid: {', '.join(names)}")
        return str(value)

    def entry(key: str) -> object:
        if key not in table:
            raise ValueError(f"hand.toml fingers.{key}: missing")
        return table[key]

    thumb = finger(entry("thumb"), "thumb")
    opposing_list = entry("opposing_default")
    if not isinstance(opposing_list, list) or not opposing_list:
        raise ValueError(f"hand.toml fingers.opposing_default: need a non-empty list of fingers, got {opposing_list!r}")
    opposing = tuple(finger(f, f"opposing_default[{i}]") for i, f in enumerate(opposing_list))
    if thumb in opposing:
        raise ValueError(f"hand.toml fingers.opposing_default: the thumb {thumb!r} cannot oppose itself")
    pairs = []
    for i, pair in enumerate(entry("collision_pairs")):
        if not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]:
            raise ValueError(f"hand.toml fingers.collision_pairs[{i}]: need two different fingers, got {pair!r}")
        pairs.append((finger(pair[0], f"collision_pairs[{i}][0]"), finger(pair[1], f"collision_pairs[{i}][1]")))
    return FingerRoles(names, tip_sites, thumb, opposing, tuple(pairs))


def load_hand(name: str, robots_dir: Path = DEFAULT_ROBOTS_DIR) -> Hand:
    folder = robots_dir / name
    if not (folder / "hand.toml").is_file():
        raise InvalidRequest(
            "hand", f"unknown hand {name!r}; available: {', '.join(available_hands(robots_dir))}"
        )
    with open(folder / "hand.toml", "rb") as f:
        hand_toml = tomllib.load(f)
    with open(folder / "objects.toml", "rb") as f:
        objects_toml = tomllib.load(f)
    motors = motors_from_toml(hand_toml)
    configurations = {
        int(c["id"]): ObjectConfig(
            id=int(c["id"]),
            name=c["name"],
            shape=c["shape"],
            dimensions_mm=tuple(float(d) for d in c["dimensions_mm"]),
            material=c["material"],
            opposition_width_mm=float(c["opposition_width_mm"]),
            size_label=float(c["size_label"]),
            in_training=bool(c["in_training"]),
            geometry_mm=tuple(float(d) for d in c["geometry_mm"]),
            opposition_along_axis=bool(c.get("opposition_along_axis", False)),
        )
        for c in objects_toml["configurations"]
    }
    cond = objects_toml["conditioning"]
    return Hand(
        name=hand_toml["name"],
        description=hand_toml.get("description", ""),
        folder=folder,
        mjcf_path=folder / hand_toml["mjcf"],
        motors=motors,
        limit_tolerance_deg=float(hand_toml["limit_tolerance_deg"]),
        grasp_types={int(k): v for k, v in objects_toml["grasp_types"].items()},
        configurations=configurations,
        shapes=tuple(cond["shapes"]),
        size_label_range=(float(cond["size_label_min"]), float(cond["size_label_max"])),
        default_size_offset=float(cond["default_size_offset"]),
        hand_toml=hand_toml,
        fingers=fingers_from_toml(hand_toml),
    )
