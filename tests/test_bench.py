"""The comparison report: its quick version runs here, and the relations the method stands on
hold in what it measured. Also the same evaluations on a local Ray cluster."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

from planner.hands import DEFAULT_MODELS_DIR, REPO_ROOT


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    subprocess.run(
        [sys.executable, "-m", "planner.bench", "--quick", "--out", str(out), "--workers", "2"],
        check=True, cwd=REPO_ROOT, capture_output=True, timeout=900,
    )
    return out, json.loads((out / "summary.json").read_text())


def test_quick_report_writes_markdown_and_every_plot(quick_report):
    out, summary = quick_report
    text = (out / "README.md").read_text()
    for png in ("fig4_reconstruction.png", "fig8_regrasp_success.png", "fig11_12_size_sweep.png"):
        assert (out / png).stat().st_size > 5000 and png in text
    assert "Table 2" in text and "| CVAE |" in text


def test_decoded_fingertip_distance_grows_with_the_size_label_in_the_training_range(quick_report):
    sweep = quick_report[1]["size_sweep"]
    assert sweep["slope_training_range_mm_per_label"] > 0
    sizes, mean = np.array(sweep["sizes"]), np.array(sweep["mean_mm"])
    assert mean[np.argmin(np.abs(sizes - 1.0))] > mean[np.argmin(np.abs(sizes - 0.0))]


def test_cvae_space_is_smooth_and_beats_the_mean_posture(quick_report):
    summary = quick_report[1]
    smooth = summary["smoothness"]["cvae"]
    assert all(np.isfinite(smooth[n]["mean"]) and smooth[n]["mean"] > 0 for n in ("5", "15", "25"))
    assert smooth["5"]["mean"] > smooth["15"]["mean"] > smooth["25"]["mean"]
    assert summary["reconstruction_2d"]["cvae"] < summary["mean_posture_mse_deg2"]


def test_reconstruction_improves_with_latent_dimension_for_pca(quick_report):
    rows = {r["latent_dim"]: r["mse_deg2"] for r in quick_report[1]["reconstruction"] if r["model"] == "pca"}
    dims = sorted(rows)
    assert all(rows[a] > rows[b] for a, b in zip(dims, dims[1:]))


def test_every_model_and_planner_was_simulated(quick_report):
    summary = quick_report[1]
    regrasp = summary["regrasp"]
    assert "JOINT_LINEAR" in regrasp and "cvae LINEAR size -0.5" in regrasp and "cvae OPTIMISED" in regrasp
    assert {label.split()[0] for label in regrasp} >= {"pca", "ae", "vae", "cvae", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"}
    for s in regrasp.values():
        assert s["n_trajectories"] == summary["pairs"] and 0.0 <= s["held_run_rate"] <= 1.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_same_evaluations_on_a_local_ray_cluster_give_the_same_results(ctx, data_dir):
    ray_cli = shutil.which("ray", path=str(REPO_ROOT / ".venv" / "bin")) or shutil.which("ray")
    if ray_cli is None:
        pytest.fail("ray is not installed: pip install -e '.[dev]'")
    from planner.bench.evaluate import RegraspTask, Variant, map_tasks, run_regrasp_task
    from planner.bench.pairs import paper_pairs
    from planner.data import load_grasp_data
    from planner.types import PlannerKind

    pairs = paper_pairs(ctx.hand, load_grasp_data(ctx.hand, data_dir), per_configuration=1)[:4]
    variant = Variant("cvae LINEAR size -0.5", "cvae", PlannerKind.LINEAR, -0.5)
    tasks = [
        RegraspTask("icub", str(DEFAULT_MODELS_DIR), variant, k, p.configuration_id, tuple(p.initial_deg), tuple(p.target_deg), 2)
        for k, p in enumerate(pairs)
    ]
    port = _free_port()
    # Loopback only: the cluster's head and workers stay on this machine.
    subprocess.run(
        [ray_cli, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2",
         "--include-dashboard=false", "--disable-usage-stats"],
        check=True, capture_output=True, timeout=120,
    )
    try:
        on_ray = map_tasks(run_regrasp_task, tasks, 0, f"127.0.0.1:{port}", "ray")
    finally:
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, timeout=60)
    local = map_tasks(run_regrasp_task, tasks, 0, None, "local")
    assert on_ray == local
