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
def server_address(ctx):
    """The real server with its pool of 2 worker processes, as server.py runs it."""
    from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR
    from planner.service.pool import PlanningPool, PoolConfig
    from planner.service.server import create_server

    pool = PlanningPool(PoolConfig("icub", DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=2, max_in_flight=8), ctx)
    running = create_server(ctx, pool, "127.0.0.1:0")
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
