"""A recorded run's scene posed at its samples, for the viewer (planner/viewer): the MuJoCo
model from the recording's attachment, its joints and object set from each sample."""

from __future__ import annotations

import mujoco
import numpy as np

from planner.export.types import FileError, RunRecording

# The viewer's colours, RGBA: the hand warm and the object blue, apart from each other and from
# the viewer's white background whatever the hand's MJCF says (its grey pads vanish on white).
HAND_RGBA = (0.86, 0.55, 0.30, 1.0)
OBJECT_RGBA = (0.15, 0.45, 0.95, 1.0)


class Replay:
    """The recorded scene; ``pose(k)`` sets ``data`` to sample k (kinematics only: the recording
    holds the states, nothing is simulated)."""

    def __init__(self, recording: RunRecording, source: str = "recording") -> None:
        try:
            self.model = mujoco.MjModel.from_binary_path("scene.mjb", {"scene.mjb": recording.scene_mjb})
        except Exception as error:  # MuJoCo raises a bare Exception/ValueError for a bad or other-version model
            raise FileError(f"{source}: scene.mjb", f"MuJoCo {mujoco.__version__} cannot load the scene ({error})") from None
        self.data = mujoco.MjData(self.model)
        self.recording = recording
        try:
            self._joint_qpos = np.array([self.model.joint(n).qposadr[0] for n in recording.joint_names], dtype=int)
            self._object_qpos = int(self.model.joint(recording.object_joint).qposadr[0])
            object_body = int(self.model.joint(recording.object_joint).bodyid[0])
        except KeyError as error:
            raise FileError(f"{source}: joint names", f"the scene has no joint {error}") from None
        self.object_body = object_body
        for g in range(self.model.ngeom):
            if self.model.geom_rgba[g, 3] == 0:
                continue  # invisible on purpose
            is_object = self.model.geom_bodyid[g] == object_body
            self.model.geom_rgba[g] = OBJECT_RGBA if is_object else HAND_RGBA
            self.model.geom_matid[g] = -1  # the colour above, not a material's

    @property
    def object_radius_m(self) -> float:
        """The radius of the object's bounding sphere (where the viewer marks the failure)."""
        geoms = np.flatnonzero(self.model.geom_bodyid == self.object_body)
        return float(self.model.geom_rbound[geoms].max()) if geoms.size else 0.02

    @property
    def n_samples(self) -> int:
        return len(self.recording.times_s)

    def pose(self, k: int) -> mujoco.MjData:
        r = self.recording
        self.data.qpos[self._joint_qpos] = r.joint_rad[k]
        self.data.qpos[self._object_qpos : self._object_qpos + 3] = r.object_position_m[k]
        self.data.qpos[self._object_qpos + 3 : self._object_qpos + 7] = r.object_quat_wxyz[k]
        mujoco.mj_kinematics(self.model, self.data)
        return self.data
