"""A grasp library derived from the recorded data: one representative posture per
(object configuration, grasp type) that occurs, so clients can name grasps instead of sending joints.

The representative is the group's medoid (the recorded grasp with the least summed distance to
the others): a posture a person actually commanded, not an average that nobody recorded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.data import GraspData, conditions_of
from planner.errors import InvalidRequest
from planner.hands import Hand
from planner.synergy.exported import ExportedCVAE
from planner.types import frozen_array


@dataclass(frozen=True)
class LibraryEntry:
    configuration_id: int
    grasp_type: str
    positions_deg: np.ndarray  # shape (n_motors,)
    latent: np.ndarray  # encoder mean under the configuration's condition
    data_row: int  # row of grasps.npy it was taken from
    n_recorded: int  # grasps of this (configuration, type) in the data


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

    def save(self, path: Path, hand: str, model: str) -> None:
        payload = {
            "hand": hand,
            "model": model,
            "representative": "medoid of the recorded grasps of each (configuration, grasp type)",
            "entries": [
                {
                    "configuration_id": e.configuration_id,
                    "grasp_type": e.grasp_type,
                    "data_row": e.data_row,
                    "n_recorded": e.n_recorded,
                    "positions_deg": [round(float(v), 6) for v in e.positions_deg],
                    "latent": [round(float(v), 9) for v in e.latent],
                }
                for e in self.entries
            ],
        }
        path.write_text(json.dumps(payload, indent=1) + "\n")

    @classmethod
    def load(cls, path: Path) -> "GraspLibrary":
        payload = json.loads(path.read_text())
        return cls(
            tuple(
                LibraryEntry(
                    configuration_id=int(e["configuration_id"]),
                    grasp_type=e["grasp_type"],
                    positions_deg=frozen_array(e["positions_deg"]),
                    latent=frozen_array(e["latent"]),
                    data_row=int(e["data_row"]),
                    n_recorded=int(e["n_recorded"]),
                )
                for e in payload["entries"]
            )
        )


def build_library(hand: Hand, data: GraspData, synergy: ExportedCVAE) -> GraspLibrary:
    entries = []
    for configuration_id in sorted(hand.configurations):
        for type_id, type_name in sorted(hand.grasp_types.items()):
            rows = np.flatnonzero((data.configuration_ids == configuration_id) & (data.grasp_type_ids == type_id))
            if rows.size == 0:
                continue
            group = data.positions_deg[rows]
            pairwise = np.linalg.norm(group[:, None, :] - group[None, :, :], axis=-1)
            medoid = int(rows[np.argmin(pairwise.sum(axis=1))])
            posture = data.positions_deg[medoid]
            condition = conditions_of(hand, np.array([configuration_id]))[0]
            entries.append(
                LibraryEntry(
                    configuration_id=configuration_id,
                    grasp_type=type_name,
                    positions_deg=frozen_array(posture),
                    latent=frozen_array(synergy.encode(posture, condition)),
                    data_row=medoid,
                    n_recorded=int(rows.size),
                )
            )
    return GraspLibrary(tuple(entries))
