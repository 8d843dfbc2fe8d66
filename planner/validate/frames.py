"""Draw simulated states with MuJoCo's offscreen renderer (no planning here: planner.render plans,
validates and calls this)."""

from __future__ import annotations

import mujoco
import numpy as np

from planner.validate.protocol import STATE_SPEC


def camera() -> mujoco.MjvCamera:
    # Gravity is +z (palm down): look up at the palmar side from below and in front.
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.04, -0.01, 0.03]
    cam.distance = 0.28
    cam.azimuth = 200.0
    cam.elevation = -160.0
    return cam


def render_frames(model: mujoco.MjModel, states: np.ndarray, every: int, width: int, height: int) -> list[np.ndarray]:
    """RGB images (height, width, 3) of every ``every``-th row of ``states`` (full physics states,
    STATE_SPEC). Enlarges ``model``'s offscreen buffer to fit: pass a model of its own (a run's
    perturbed copy), not one shared across requests."""
    model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
    model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    data = mujoco.MjData(model)
    cam = camera()
    frames = []
    with mujoco.Renderer(model, height, width) as renderer:
        for k in range(0, states.shape[0], every):
            mujoco.mj_setState(model, data, states[k], STATE_SPEC)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, cam)
            frames.append(renderer.render().copy())
    return frames
