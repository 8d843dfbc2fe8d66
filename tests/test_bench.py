"""The comparison report: its quick version runs here, and the relations the method stands on
hold in what it measured. Also the same evaluations on a local Ray cluster."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from planner.hands import DEFAULT_MODELS_DIR, REPO_ROOT
from planner.service.ports import free_port


# The quick report takes about a minute (most of it the reconstruction sweep): its tests are
# marked slow, out of the default run; CI runs them (make test-slow).
@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    subprocess.run(
        [sys.executable, "-m", "planner.bench", "--quick", "--out", str(out), "--workers", "2"],
        check=True, cwd=REPO_ROOT, capture_output=True, timeout=900,
    )
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_quick_report_writes_markdown_and_every_plot(quick_report):
    out, summary = quick_report
    text = (out / "README.md").read_text()
    for png in ("fig4_reconstruction.png", "fig8_regrasp_success.png", "fig11_12_size_sweep.png"):
        assert (out / png).stat().st_size > 5000 and png in text
    assert "Table 2" in text and "| CVAE |" in text


@pytest.mark.slow
def test_decoded_fingertip_distance_grows_with_the_size_label_in_the_training_range(quick_report):
    sweep = quick_report[1]["size_sweep"]
    assert sweep["slope_training_range_mm_per_label"] > 0
    sizes, mean = np.array(sweep["sizes"]), np.array(sweep["mean_mm"])
    assert mean[np.argmin(np.abs(sizes - 1.0))] > mean[np.argmin(np.abs(sizes - 0.0))]


@pytest.mark.slow
def test_cvae_space_is_smooth_and_beats_the_mean_posture(quick_report):
    summary = quick_report[1]
    smooth = summary["smoothness"]["cvae"]
    assert all(np.isfinite(smooth[n]["mean"]) and smooth[n]["mean"] > 0 for n in ("5", "15", "25"))
    assert smooth["5"]["mean"] > smooth["15"]["mean"] > smooth["25"]["mean"]
    assert summary["reconstruction_2d"]["cvae"] < summary["mean_posture_mse_deg2"]


@pytest.mark.slow
def test_reconstruction_improves_with_latent_dimension_for_pca(quick_report):
    rows = {r["latent_dim"]: r["mse_deg2"] for r in quick_report[1]["reconstruction"] if r["model"] == "pca"}
    dims = sorted(rows)
    assert all(rows[a] > rows[b] for a, b in zip(dims, dims[1:]))


@pytest.mark.slow
def test_every_model_and_planner_was_simulated(quick_report):
    summary = quick_report[1]
    regrasp = summary["regrasp"]
    assert "JOINT_LINEAR" in regrasp and "cvae LINEAR size -0.5" in regrasp and "cvae OPTIMISED" in regrasp
    # the search with the physics in the loop, with its own estimate on scenes the validation never uses
    for label in ("cvae SIMULATED", "SIMULATED joint"):
        assert 0.0 <= regrasp[label]["search_estimate"] <= 1.0
    assert {label.split()[0] for label in regrasp} >= {"pca", "ae", "vae", "cvae", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"}
    for s in regrasp.values():
        assert s["n_trajectories"] == summary["pairs"] and 0.0 <= s["held_run_rate"] <= 1.0


@pytest.fixture
def ray_head(monkeypatch):
    """A one-node Ray cluster on loopback with token authentication, as a deployment runs one.

    The token and the session files live in a temporary directory of this test; the head runs
    in its own process session, and only that session is stopped (``ray stop`` would stop every
    Ray process on the machine).
    """
    ray_cli = shutil.which("ray", path=str(REPO_ROOT / ".venv" / "bin")) or shutil.which("ray")
    if ray_cli is None:
        pytest.fail("ray is not installed: make test installs it from requirements.lock")
    # A short path: Ray's Unix sockets live under --temp-dir, and socket paths are limited to 107 bytes.
    root = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))
    token_path = root / "auth_token"
    token_path.write_text(secrets.token_hex(32))
    token_path.chmod(0o600)
    auth = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token_path)}
    for name, value in auth.items():
        monkeypatch.setenv(name, value)  # the driver in this process authenticates with the same token
    port = free_port()
    head = subprocess.Popen(
        [ray_cli, "start", "--head", "--block", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2",
         f"--temp-dir={root / 'session'}", "--include-dashboard=false", "--disable-usage-stats"],
        env={**os.environ, **auth}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not (root / "session" / "ray_current_cluster").exists():
            if head.poll() is not None:
                pytest.fail(f"ray start exited with {head.returncode}: {head.stderr.read().decode()[-2000:]}")
            if time.monotonic() > deadline:
                pytest.fail("the Ray head did not come up in 120 s")
            time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        _stop_session(head)
        shutil.rmtree(root, ignore_errors=True)


def _stop_session(head: subprocess.Popen) -> None:
    """SIGTERM to ``ray start --block``, which shuts down the processes it started; then SIGKILL
    to anything of its process group that outlived it. Nothing outside that group is touched."""
    head.terminate()
    try:
        head.wait(timeout=30)
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(head.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    head.wait(timeout=10)


def test_the_same_evaluations_on_a_local_ray_cluster_give_the_same_results(ctx, data_dir, ray_head):
    from planner.bench.evaluate import RegraspTask, Variant, map_tasks, run_regrasp_task
    from planner.bench.pairs import paper_pairs
    from planner.data import load_grasp_data
    from planner.types import PlannerKind

    pairs = paper_pairs(ctx.hand, load_grasp_data(ctx.hand, data_dir), per_configuration=1)[:4]
    variant = Variant("cvae LINEAR size -0.5", "cvae", PlannerKind.LINEAR, -0.5)
    # a search in simulation too: another process, the same plan
    searched = Variant("SIMULATED joint", "cvae", PlannerKind.SIMULATED, -0.5, search_space="joint")
    tasks = [
        RegraspTask("icub", str(DEFAULT_MODELS_DIR), v, k, p.configuration_id, tuple(p.initial_deg), tuple(p.target_deg), 2)
        for v, chosen in ((variant, pairs), (searched, pairs[:2]))
        for k, p in enumerate(chosen)
    ]

    def untimed(results: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if not k.endswith("_ms")} for r in results]

    on_ray = map_tasks(run_regrasp_task, tasks, 0, ray_head, "ray")
    local = map_tasks(run_regrasp_task, tasks, 0, None, "local")
    assert untimed(on_ray) == untimed(local)
    assert all(r["search_scenes"] == 3 for r in local if r["variant"] == "SIMULATED joint")
    # The head is authenticated for real: a driver with another token is turned away.
    stranger = subprocess.run(
        [sys.executable, "-c", f"import ray; ray.init(address={ray_head!r})"],
        capture_output=True, timeout=120, env={**os.environ, "RAY_AUTH_TOKEN": "not-the-token"},
    )
    assert stranger.returncode != 0 and b"auth" in (stranger.stdout + stranger.stderr).lower()
