"""Checks shared by the robot folders' tests (robots/icub, robots/shadow)."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest


def assert_pinocchio_places_the_collision_geoms_as_mujoco(
    mj_model: mujoco.MjModel, model: pin.Model, geometry: pin.GeometryModel, collision: list[int], q: np.ndarray
) -> None:
    """At Pinocchio configuration ``q`` (each MJCF hinge at the same angle in MuJoCo): every
    collision geom (``collision``: MuJoCo geom ids in Pinocchio's order) at the same place, the
    same size, capsules along the same axis (symmetric about it), boxes in the same orientation."""
    data = mujoco.MjData(mj_model)
    for name in model.names[1:]:
        data.qpos[mj_model.joint(name).qposadr[0]] = q[model.joints[model.getJointId(name)].idx_q]
    mujoco.mj_kinematics(mj_model, data)
    pin_data, geom_data = model.createData(), pin.GeometryData(geometry)
    pin.updateGeometryPlacements(model, pin_data, geometry, geom_data, q)
    for k, g in enumerate(collision):
        placement = geom_data.oMg[k]
        shape = geometry.geometryObjects[k].geometry
        np.testing.assert_allclose(placement.translation, data.geom_xpos[g], atol=1e-9)
        if mj_model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            axis_mj = data.geom_xmat[g].reshape(3, 3)[:, 2]
            assert abs(float(placement.rotation[:, 2] @ axis_mj)) == pytest.approx(1.0, abs=1e-9)
            assert (shape.radius, shape.halfLength) == pytest.approx(tuple(mj_model.geom_size[g][:2]))
        else:
            np.testing.assert_allclose(placement.rotation, data.geom_xmat[g].reshape(3, 3), atol=1e-9)
            np.testing.assert_allclose(shape.halfSide, mj_model.geom_size[g])
