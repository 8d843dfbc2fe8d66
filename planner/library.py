"""A grasp library derived from the recorded data: one representative posture per
(object configuration, grasp type) that occurs, so clients can name grasps instead of sending joints.

The representative is the group's medoid (the recorded grasp with the least summed distance to
the others): a posture a person actually commanded, not an average that nobody recorded. It
depends on the data alone, not on any synergy: planners encode the posture under the request's
own model and condition.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.data import GraspData
from planner.errors import InvalidRequest
from planner.hands import Hand
from planner.types import frozen_array


@dataclass(frozen=True)
class LibraryEntry:
    configuration_id: int
    grasp_type: str
    positions_deg: np.ndarray  # shape (n_motors,)
    data_row: int  # row of grasps.npy it was taken from


@dataclass(frozen=True)
class GraspLibrary:
    entries: tuple[LibraryEntry, ...]

    def grasp_types_for(self, configuration_id: int) -> tuple[str, ...]:
        return tuple(e.grasp_type for e in self.entries if e.configuration_id == configuration_id)

    def lookup(self, configuration_id: int, grasp_type: str, field: str) -> LibraryEntry:
        for entry in self.entries:
            if entry.configuration_id == configuration_id and entry.grasp_type == grasp_type:
                return entry
        available = self.grasp_types_for(configuration_id)
        raise InvalidRequest(
            field,
            f"no library grasp {grasp_type!r} on configuration {configuration_id}; "
            f"recorded there: {', '.join(available) or 'none'}",
        )

    def save(self, path: Path, hand: str) -> None:
        payload = {
            "hand": hand,
            "representative": "medoid of the recorded grasps of each (configuration, grasp type)",
            "entries": [
                {
                    "configuration_id": e.configuration_id,
                    "grasp_type": e.grasp_type,
                    "data_row": e.data_row,
                    "positions_deg": [round(float(v), 6) for v in e.positions_deg],
                }
                for e in self.entries
            ],
        }
        path.write_text(json.dumps(payload, indent=1) + "\n")

    @classmethod
    def load(cls, path: Path) -> "GraspLibrary":
        """Reads the keys it uses; others (such as the "latent" and "n_recorded" that earlier
        versions wrote) are ignored."""
        payload = json.loads(path.read_text())
        return cls(
            tuple(
                LibraryEntry(
                    configuration_id=int(e["configuration_id"]),
                    grasp_type=e["grasp_type"],
                    positions_deg=frozen_array(e["positions_deg"]),
                    data_row=int(e["data_row"]),
                )
                for e in payload["entries"]
            )
        )


def build_library(hand: Hand, data: GraspData) -> GraspLibrary:
    entries = []
    for configuration_id in sorted(hand.configurations):
        for type_id, type_name in sorted(hand.grasp_types.items()):
            rows = np.flatnonzero((data.configuration_ids == configuration_id) & (data.grasp_type_ids == type_id))
            if rows.size == 0:
                continue
            group = data.positions_deg[rows]
            pairwise = np.linalg.norm(group[:, None, :] - group[None, :, :], axis=-1)
            medoid = int(rows[np.argmin(pairwise.sum(axis=1))])
            entries.append(
                LibraryEntry(
                    configuration_id=configuration_id,
                    grasp_type=type_name,
                    positions_deg=frozen_array(data.positions_deg[medoid]),
                    data_row=medoid,
                )
            )
    return GraspLibrary(tuple(entries))
