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
from planner.types import Motor, ObjectConfig

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_ROBOTS_DIR = REPO_ROOT / "robots"
DEFAULT_MODELS_DIR = REPO_ROOT / "models"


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

    @property
    def n_motors(self) -> int:
        return len(self.motors)

    @property
    def motor_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.motors)

    @property
    def lower_deg(self) -> np.ndarray:
        return np.array([m.min_deg for m in self.motors])

    @property
    def upper_deg(self) -> np.ndarray:
        return np.array([m.max_deg for m in self.motors])

    @property
    def training_configuration_ids(self) -> tuple[int, ...]:
        return tuple(i for i, c in self.configurations.items() if c.in_training)

    @cached_property
    def kinematics(self):  # -> planner.kinematics.HandKinematics
        # Loaded on first use (once per hand): Pinocchio parsing costs tens of ms and not
        # every user of a Hand (the data loader, the trainer) needs it.
        from planner.kinematics import Coupling, HandKinematics

        return HandKinematics(
            self.mjcf_path,
            Coupling.from_toml(self.hand_toml),
            self.hand_toml["fingertips"]["frames"],
        )

    def limit_excess_deg(self, positions_deg: npt.ArrayLike) -> np.ndarray:
        """How far each motor is past its limit (0 inside), same shape as the input."""
        q = np.asarray(positions_deg, dtype=np.float64)
        return np.maximum(0.0, np.maximum(self.lower_deg - q, q - self.upper_deg))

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


def available_hands(robots_dir: Path = DEFAULT_ROBOTS_DIR) -> tuple[str, ...]:
    return tuple(sorted(p.parent.name for p in robots_dir.glob("*/hand.toml")))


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
    motors = tuple(
        Motor(m["name"], float(m["min_deg"]), float(m["max_deg"])) for m in hand_toml["motors"]
    )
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
    )
