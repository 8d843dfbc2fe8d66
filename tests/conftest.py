"""Shared fixtures: the real hand, the shipped models, and a real gRPC server on a free port."""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import grpc
import numpy as np
import pytest

from planner.hands import REPO_ROOT

SHARED = Path(os.environ.get("REGRASP_SHARED_DIR", REPO_ROOT.parent / "shared"))
ICUB_DIR = REPO_ROOT / "robots" / "icub"
TOLERANCE_M = 1e-4  # 0.1 mm, the FK reference's own bar


@pytest.fixture(scope="session")
def fk_reference() -> dict:
    """49 motor vectors with iKin's fingertips (REGRASP_REFERENCE_DIR overrides ../shared/reference)."""
    reference_dir = Path(os.environ.get("REGRASP_REFERENCE_DIR", SHARED / "reference"))
    return json.loads((reference_dir / "icub_fk_reference.json").read_text())


@pytest.fixture(scope="session")
def icub_toml() -> dict:
    with open(ICUB_DIR / "hand.toml", "rb") as f:
        return tomllib.load(f)


@pytest.fixture(scope="session")
def recorded_grasps_deg(data_dir) -> np.ndarray:
    """The recorded data set's motor angles, shape (536, 9)."""
    return np.load(data_dir / "grasps.npy")


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return SHARED


@pytest.fixture(scope="session")
def data_dir() -> Path:
    from planner.data import resolve_data_dir

    return resolve_data_dir("icub")


@pytest.fixture(scope="session")
def ctx():
    from planner.planning import load_context

    return load_context("icub")


@pytest.fixture(scope="session")
def shadow_ctx():
    from planner.planning import load_context

    return load_context("shadow")


@pytest.fixture(scope="session")
def server_address(ctx, shadow_ctx):
    """The real server with its pool of 2 worker processes, as server.py runs it, serving both
    hands (server.py --hand icub --hand shadow)."""
    from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR
    from planner.planning import ServedHands
    from planner.service.pool import PlanningPool, PoolConfig
    from planner.service.server import create_server

    served = ServedHands.of(ctx, shadow_ctx)
    pool = PlanningPool(PoolConfig(served.names, DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=2, max_in_flight=8), served)
    running = create_server(served, pool, "127.0.0.1:0")
    running.server.start()
    yield f"127.0.0.1:{running.port}"
    running.stop(0)


@pytest.fixture(scope="session")
def channel(server_address):
    with grpc.insecure_channel(server_address) as ch:
        grpc.channel_ready_future(ch).result(timeout=10)
        yield ch


@pytest.fixture(scope="session")
def stub(channel):
    from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc

    return regrasp_pb2_grpc.RegraspPlannerStub(channel)


@pytest.fixture(scope="session")
def mujoco_fingertips_m(icub_toml):
    """Fingertip sites by MuJoCo, independent of planner.kinematics (Pinocchio) and its coupling code.

    Returns f(motors_deg (n, 9)) -> (n, n_tips, 3) metres in the palm frame (the top-level
    body), tips in hand.toml's [fingertips] order. The coupling is applied from hand.toml's
    rows here, by joint name, and MuJoCo's mj_kinematics places the sites.
    """
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(ICUB_DIR / icub_toml["mjcf"]))
    rows = np.array([j["coeffs"] for j in icub_toml["joints"]], dtype=float)
    offsets_deg = np.array([j.get("offset_deg", 0.0) for j in icub_toml["joints"]], dtype=float)
    qpos_index = [model.jnt_qposadr[model.joint(j["name"]).id] for j in icub_toml["joints"]]
    site_ids = [model.site(name).id for name in icub_toml["fingertips"]["frames"]]
    palm = model.body(1).id  # the fixed top-level body: Pinocchio's world frame

    def fingertips_m(motors_deg) -> np.ndarray:
        motors = np.atleast_2d(np.asarray(motors_deg, dtype=float))
        out = np.empty((len(motors), len(site_ids), 3))
        data = mujoco.MjData(model)
        for n, m in enumerate(motors):
            data.qpos[:] = 0.0
            data.qpos[qpos_index] = np.deg2rad(offsets_deg + rows @ m)
            mujoco.mj_kinematics(model, data)
            rotation, origin = data.xmat[palm].reshape(3, 3), data.xpos[palm]
            out[n] = (data.site_xpos[site_ids] - origin) @ rotation  # R^T (p - o), row-wise
        return out

    return fingertips_m


@pytest.fixture(scope="session")
def mujoco_aperture_deviation_mm(icub_toml, mujoco_fingertips_m):
    """f(positions_deg (n, 9)) -> max_i |D_i - straight blend of D_0 and D_N|, mm, with D the
    distance of MuJoCo's thumb site to the mean site of hand.toml's fingers.opposing_default
    (paper 000's thumb-index aperture): the aperture metric worked out without planner code."""
    order = [frame.removesuffix("_tip") for frame in icub_toml["fingertips"]["frames"]]
    fingers = icub_toml.get("fingers", {})
    thumb = order.index(fingers.get("thumb", "thumb"))
    opposing = [order.index(f) for f in fingers.get("opposing_default", ["index"])]

    def deviation_mm(positions_deg) -> float:
        tips_m = mujoco_fingertips_m(positions_deg)
        d_mm = np.sqrt(np.sum((tips_m[:, opposing].mean(axis=1) - tips_m[:, thumb]) ** 2, axis=1)) * 1000
        steps = np.arange(len(d_mm))
        blend_mm = np.interp(steps, [0, steps[-1]], [d_mm[0], d_mm[-1]])
        return float(np.max(np.abs(d_mm - blend_mm)))

    return deviation_mm
