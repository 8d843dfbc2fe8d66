"""The placements of the recorded training grasps, a warm start for the postures robots send.

A robot's posture is never exactly a recorded grasp, but it is often near one: a hand that was
commanded a library grasp, or a plan that ended at one, holds it give or take its servos. Where a
posture is within NEAR_DEG on every motor of a recorded grasp of the same object, the search of
grasp_placement.py tries that grasp's placement first, and keeps it where it is in contact at the
posture's own place on its closing path or at the recorded grasp's (the module's test: the thumb
and an opposing finger within its tolerance of the surface, nothing deeper inside); elsewhere it
searches as before.

Written by the training command (models/<hand>/placements.json, from the data and the robot's
geometry alone, like the grasp library); its entries are the search's own results, so a recorded
grasp's placement is the same with and without them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.kinematics.placement import shape_key
from planner.types import ObjectConfig

# How far (deg, on every motor) a posture may be from a recorded grasp for that grasp's
# placement to be tried. 120 fresh iCub postures (draw 7) moved by up to 1 deg: 116 kept their
# recorded grasp's placement; by up to 3 deg: 96 (Shadow 116 and 63). The static hold of the
# training grasps so moved (3 runs each, bench.validate --static-only --perturb-deg 1|3): iCub
# 805 / 792 of 990 runs against 804 / 788 searched from scratch, Shadow 630 / 619 of 813 against
# 626 / 622 (draw 11; over draws 11-13 the Shadow's 2 / 6 runs fewer on average, the iCub's as
# many: report/measurements.md). Beyond 4 deg no such check was made.
NEAR_DEG = 4.0


@dataclass(frozen=True, eq=False)
class RecordedPlacement:
    configuration_id: int
    data_row: int  # row of grasps.npy
    positions_deg: np.ndarray  # (n_motors,)
    open_deg: np.ndarray  # the pre-shape it closed from (Hand.preshape_deg)
    pose: pin.SE3  # the object's body frame in the palm frame (GraspPlacement.pose)
    opposing: tuple[str, ...]
    span_fraction: float


@dataclass(frozen=True, eq=False)
class RecordedPlacements:
    """Per object shape (placement.shape_key), its recorded grasps' placements."""

    hand: str
    by_shape: dict[tuple, tuple[RecordedPlacement, ...]]

    def __post_init__(self) -> None:
        stacked = {key: np.array([e.positions_deg for e in entries]) for key, entries in self.by_shape.items()}
        object.__setattr__(self, "_postures_deg", stacked)

    @classmethod
    def grouped(cls, hand: str, entries: list[RecordedPlacement], configurations: dict[int, ObjectConfig]) -> "RecordedPlacements":
        """``entries`` keyed by their configurations' object shapes (Hand.configurations)."""
        by_shape: dict[tuple, list[RecordedPlacement]] = {}
        for entry in entries:
            by_shape.setdefault(shape_key(configurations[entry.configuration_id]), []).append(entry)
        return cls(hand, {key: tuple(group) for key, group in by_shape.items()})

    def near(self, key: tuple, held_deg: np.ndarray) -> RecordedPlacement | None:
        """The recorded grasp of this shape nearest ``held_deg`` (the largest motor difference;
        the first of the nearest), if within NEAR_DEG on every motor."""
        postures = self._postures_deg.get(key)  # type: ignore[attr-defined]
        if postures is None:
            return None
        gaps = np.max(np.abs(postures - held_deg), axis=1)
        k = int(np.argmin(gaps))
        return self.by_shape[key][k] if gaps[k] <= NEAR_DEG else None

    def save(self, path: Path) -> None:
        # repr-exact floats (json writes them so), so a recorded grasp's placement reads back to the bit
        entries = [e for group in self.by_shape.values() for e in group]
        header = {"hand": self.hand, "what": "the object placement (planner/kinematics/grasp_placement.py) of every recorded training grasp"}
        rows = [
            {
                "configuration_id": e.configuration_id,
                "data_row": e.data_row,
                "positions_deg": [float(v) for v in e.positions_deg],
                "open_deg": [float(v) for v in e.open_deg],
                "rotation": [float(v) for v in e.pose.rotation.ravel()],
                "translation_m": [float(v) for v in e.pose.translation],
                "opposing": list(e.opposing),
                "span_fraction": float(e.span_fraction),
            }
            for e in sorted(entries, key=lambda e: e.data_row)
        ]
        # an entry a line: diffs show which grasps' placements moved
        body = ",\n".join(json.dumps(row) for row in rows)
        path.write_text(json.dumps(header)[:-1] + ', "entries": [\n' + body + "\n]}\n")

    @classmethod
    def load(cls, path: Path, hand: str, n_motors: int, configurations: dict[int, ObjectConfig]) -> "RecordedPlacements":
        """The table of ``hand`` (its motor count, its Hand.configurations, whose objects key the
        entries); ValueError naming the file and the entry where it is not that hand's."""
        payload = json.loads(path.read_text())
        if payload.get("hand") != hand:
            raise ValueError(f"{path}: the placements of hand {payload.get('hand')!r}, not {hand!r}")
        entries = []
        for k, e in enumerate(payload["entries"]):
            c = int(e["configuration_id"])
            if c not in configurations:
                raise ValueError(f"{path}: entry {k}: configuration {c} is not one of the hand's")
            postures = [np.array(e[name], dtype=np.float64) for name in ("positions_deg", "open_deg")]
            rotation = np.array(e["rotation"], dtype=np.float64)
            translation = np.array(e["translation_m"], dtype=np.float64)
            if any(p.shape != (n_motors,) for p in postures) or rotation.shape != (9,) or translation.shape != (3,):
                raise ValueError(f"{path}: entry {k}: want {n_motors} motors, a 3x3 rotation and a translation")
            entries.append(RecordedPlacement(
                c, int(e["data_row"]), postures[0], postures[1], pin.SE3(rotation.reshape(3, 3), translation),
                tuple(e["opposing"]), float(e["span_fraction"]),
            ))
        return cls.grouped(hand, entries, configurations)
