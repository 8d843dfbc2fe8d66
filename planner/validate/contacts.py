"""Which fingers touch the object in a simulated state: MuJoCo's contacts and mj_contactForce."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from planner.validate.protocol import STATE_SPEC
from planner.validate.scene import PALM, SceneModel


@dataclass(frozen=True)
class ObjectContacts:
    parts: tuple[str, ...]  # fingers (hand order), then "palm", that touch the object
    n_contacts: int
    normal_force_n: float


def object_contacts(
    scene: SceneModel, model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray, ctrl: np.ndarray
) -> ObjectContacts:
    """Contacts of the object in ``state`` (a FULLPHYSICS row of a rollout) under ``ctrl``.

    mj_forward recomputes the contacts and the constraint forces of that state; rollout returns
    states only, and these few forwards (one per waypoint) are cheap next to the steps.
    """
    mujoco.mj_setState(model, data, state, STATE_SPEC)
    data.ctrl[:] = ctrl
    data.eq_active[:] = 0
    data.xfrc_applied[:] = 0.0
    mujoco.mj_forward(model, data)
    force = np.zeros(6)
    touching, n_contacts, normal_n = set(), 0, 0.0
    for i in range(data.ncon):
        contact = data.contact[i]
        g1, g2 = int(contact.geom[0]), int(contact.geom[1])
        if scene.object_geom not in (g1, g2) or contact.exclude != 0:
            continue
        mujoco.mj_contactForce(model, data, i, force)
        if force[0] <= 0.0:  # within the margin but not pushing: not a touch
            continue
        other = g2 if g1 == scene.object_geom else g1
        touching.add(scene.geom_part[other])
        n_contacts += 1
        normal_n += float(force[0])  # contact frame: x is the normal
    order = (*scene.fingers.names, PALM)
    return ObjectContacts(tuple(p for p in order if p in touching), n_contacts, normal_n)
