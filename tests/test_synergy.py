"""The CVAE: training is deterministic, the export equals torch, the shipped files are consistent."""

from __future__ import annotations

import hashlib
import json
import tomllib

import casadi
import numpy as np
import pytest

from planner.data import conditions_of, load_grasp_data, training_subset
from planner.hands import load_hand
from planner.synergy.exported import load_synergy
from planner.synergy.evaluate import latent_box, reconstruction_mse_deg2, smoothness
from planner.synergy.train_cvae import CvaeConfig, torch_decode, train_cvae

from tests.conftest import ICUB_DIR


@pytest.fixture(scope="module")
def training(data_dir):
    hand = load_hand("icub")
    train = training_subset(hand, load_grasp_data(hand, data_dir))
    return hand, train, conditions_of(hand, train.configuration_ids)


def test_training_subset_is_the_papers_330_grasps(training):
    hand, train, conditions = training
    assert len(train) == 330
    assert set(np.unique(train.configuration_ids)) == {1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 17, 18}
    # size labels exactly as paper 000 Table 1, shape one-hot ball/cylinder/box
    assert set(np.unique(conditions[:, 0])) == {0.0, 0.5, 1.0}
    assert np.all(conditions[:, 1:].sum(axis=1) == 1.0)
    ball = train.configuration_ids == 2
    assert np.all(conditions[ball] == [0.5, 1.0, 0.0, 0.0])


def test_same_seed_gives_the_same_model_and_another_seed_does_not(training):
    _, train, conditions = training
    short = CvaeConfig(epochs=150)
    a, _, _ = train_cvae(train.positions_deg, conditions, short)
    b, _, _ = train_cvae(train.positions_deg, conditions, short)
    c, _, _ = train_cvae(train.positions_deg, conditions, CvaeConfig(epochs=150, seed=1))
    for wa, wb in zip(a.decoder.weights, b.decoder.weights):
        np.testing.assert_array_equal(wa, wb)
    assert not np.allclose(a.decoder.weights[0], c.decoder.weights[0])


@pytest.mark.parametrize("size_label", ["input", "linear"])
def test_exported_decoder_numpy_and_casadi_equal_torch(training, size_label):
    """numpy, CasADi and the optimiser's batched graph equal torch, for the paper's decoder and the
    linear-label one (issue 11)."""
    from planner.optimise.decoder import DecoderFunctions

    _, train, conditions = training
    exported, net, _ = train_cvae(train.positions_deg, conditions, CvaeConfig(epochs=100, size_label=size_label))
    rng = np.random.default_rng(0)
    z = rng.normal(size=(20, 2)) * 1.5
    c = conditions[rng.integers(0, len(conditions), size=20)]
    reference = np.vstack([torch_decode(net, exported, z[i], c[i]) for i in range(20)])
    np.testing.assert_allclose(exported.decode(z, c), reference, atol=1e-6, rtol=0)
    symbolic = np.hstack([exported.casadi_decoder(z=z[i], c=c[i])["q"].full() for i in range(20)]).T
    np.testing.assert_allclose(symbolic, reference, atol=1e-6, rtol=0)
    batch = DecoderFunctions(exported).batch(z, c[0]).positions_deg
    np.testing.assert_allclose(batch, exported.decode(z, c[0]), atol=1e-9, rtol=0)


def test_linear_label_decoder_is_saved_whole_and_moves_a_shape_one_way(training, tmp_path):
    """The linear-label CVAE (issue 11) loads back from its files, and lowering the label shifts
    every posture of a shape by the same angles (a network taking the label as an input does not)."""
    _, train, conditions = training
    exported, _, _ = train_cvae(train.positions_deg, conditions, CvaeConfig(epochs=100, size_label="linear"))
    rng = np.random.default_rng(1)
    z = rng.normal(size=(12, 2)) * 1.5
    c = conditions[rng.integers(0, len(conditions), size=12)]
    exported.save(tmp_path)
    loaded = load_synergy(tmp_path.parent, tmp_path.name, exported.name)
    np.testing.assert_array_equal(loaded.decode(z, c), exported.decode(z, c))

    ball, lower = np.array([0.5, 1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0])
    shift = exported.decode(z, lower) - exported.decode(z, ball)
    np.testing.assert_allclose(shift, np.broadcast_to(shift[0], shift.shape), atol=1e-9)
    assert np.abs(shift[0]).max() > 1e-3  # the label does move the posture
    plain, _, _ = train_cvae(train.positions_deg, conditions, CvaeConfig(epochs=100))
    plain_shift = plain.decode(z, lower) - plain.decode(z, ball)
    assert np.abs(plain_shift - plain_shift[0]).max() > 1e-3


def test_casadi_decoder_jacobian_matches_finite_differences(ctx):
    synergy = ctx.synergies["cvae"]
    z = casadi.SX.sym("z", 2)
    c = np.array([0.5, 1.0, 0.0, 0.0])
    jac = casadi.Function("j", [z], [casadi.jacobian(synergy.casadi_decoder(z, c), z)])
    z0 = np.array([0.3, -0.4])
    analytic = jac(z0).full()
    eps = 1e-6
    numeric = np.stack(
        [(synergy.decode(z0 + eps * e, c) - synergy.decode(z0 - eps * e, c)) / (2 * eps) for e in np.eye(2)], axis=1
    )
    np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-6)


SHIPPED = ["cvae", "vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"]


@pytest.fixture(scope="module")
def recorded_training(data_dir) -> tuple[np.ndarray, np.ndarray]:
    """The training grasps (n, 9) and their condition vectors (n, 4), read from the data files
    and objects.toml here, without planner.data: the metrics are checked against these."""
    with open(ICUB_DIR / "objects.toml", "rb") as f:
        objects = tomllib.load(f)
    shapes = objects["conditioning"]["shapes"]
    configurations = {c["id"]: c for c in objects["configurations"]}
    positions = np.load(data_dir / "grasps.npy")
    ids = np.load(data_dir / "labels.npy")[:, 0].astype(int)
    keep = np.array([configurations[i]["in_training"] for i in ids])
    conditions = np.array(
        [[configurations[i]["size_label"]] + [float(configurations[i]["shape"] == s) for s in shapes] for i in ids[keep]]
    )
    return positions[keep], conditions


def _smoothness_by_neighbours(synergy, grid_n: int, box: np.ndarray, conditions: np.ndarray) -> np.ndarray:
    """Every horizontal and vertical neighbour distance of the grid_n x grid_n grid over box, deg,
    walked point by point (paper 000 Sect. 4)."""
    step = (box[:, 1] - box[:, 0]) / (grid_n - 1)
    grid = np.array([[box[0, 0] + i * step[0], box[1, 0] + j * step[1]] for i in range(grid_n) for j in range(grid_n)])
    distances = []
    for condition in conditions:
        q = synergy.decode(grid, condition)
        at = lambda i, j: q[i * grid_n + j]  # noqa: E731
        for i in range(grid_n):
            for j in range(grid_n):
                if i + 1 < grid_n:
                    distances.append(np.sqrt(np.sum((at(i + 1, j) - at(i, j)) ** 2)))
                if j + 1 < grid_n:
                    distances.append(np.sqrt(np.sum((at(i, j + 1) - at(i, j)) ** 2)))
    return np.array(distances)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_model_names_the_data_it_saw(ctx, data_dir, recorded_training, name):
    record = load_synergy(ctx.models_dir, "icub", name).info["data"]
    digest = hashlib.sha256((data_dir / "grasps.npy").read_bytes() + (data_dir / "labels.npy").read_bytes()).hexdigest()
    assert record["sha256"] == digest
    assert record["n_grasps"] == len(np.load(data_dir / "grasps.npy")) == 536
    assert record["n_training"] == len(recorded_training[0]) == 330


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_metrics_equal_a_recomputation_from_the_data(ctx, recorded_training, name):
    positions, conditions = recorded_training
    synergy = ctx.synergies[name]
    metrics = synergy.info["metrics"]
    z = synergy.encode(positions, conditions)
    error = synergy.decode(z, conditions) - positions
    assert metrics["reconstruction_mse_deg2"] == pytest.approx(np.mean(error**2), rel=1e-6)
    assert metrics["reconstruction_rmse_deg"] == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-6)
    # one standard deviation of the encodings about their mean, per axis
    box = np.array(metrics["latent_box"])
    np.testing.assert_allclose(box[:, 0], z.mean(axis=0) - z.std(axis=0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(box[:, 1], z.mean(axis=0) + z.std(axis=0), rtol=1e-6, atol=1e-9)
    # a conditional model over each distinct training condition; the others decode one grid
    distinct = np.array(sorted({tuple(c) for c in conditions})) if synergy.conditional else conditions[:1]
    for grid_n in (5, 15, 25):
        distances = _smoothness_by_neighbours(synergy, grid_n, box, distinct)
        assert len(distances) == 2 * grid_n * (grid_n - 1) * len(distinct)
        shipped = metrics["smoothness_deg"][str(grid_n)]
        assert shipped["mean"] == pytest.approx(distances.mean(), rel=1e-6), grid_n
        assert shipped["std"] == pytest.approx(distances.std(), rel=1e-6), grid_n


def test_shipped_pca_error_is_the_variance_its_two_components_leave_out(ctx, recorded_training):
    # PCA's mean squared reconstruction error is the sum of the discarded covariance
    # eigenvalues (population covariance) spread over the 9 motors
    positions, _ = recorded_training
    eigenvalues = np.linalg.eigvalsh(np.cov(positions, rowvar=False, bias=True))  # ascending
    expected = eigenvalues[:-2].sum() / positions.shape[1]
    assert ctx.synergies["pca"].info["metrics"]["reconstruction_mse_deg2"] == pytest.approx(expected, rel=1e-6)


def test_cvae_reconstructs_better_than_the_mean_posture(ctx, training):
    _, train, conditions = training
    synergy = ctx.synergies["cvae"]
    mean_predictor_mse = float(np.mean((train.positions_deg - train.positions_deg.mean(axis=0)) ** 2))
    assert reconstruction_mse_deg2(synergy, train.positions_deg, conditions) < 0.5 * mean_predictor_mse


def test_smoothness_shrinks_as_the_grid_refines(ctx, training):
    _, train, conditions = training
    synergy = ctx.synergies["cvae"]
    box = latent_box(synergy, train.positions_deg, conditions)
    means = [smoothness(synergy, n, box, conditions).mean_deg for n in (5, 15, 25)]
    assert means[0] > means[1] > means[2] > 0


def test_training_command_reproduces_the_shipped_files(tmp_path, ctx):
    """The committed models/icub/ is what `python -m planner.train` writes for seed 0 (within REPRODUCIBLE_RTOL)."""
    import subprocess
    import sys

    from planner.hands import REPO_ROOT

    subprocess.run(
        [sys.executable, "-m", "planner.train", "--hand", "icub", "--only", "cvae", "--models", str(tmp_path)],
        check=True, cwd=REPO_ROOT, capture_output=True, timeout=300,
    )
    retrained, shipped = tmp_path / "icub", ctx.models_dir / "icub"
    with np.load(retrained / "cvae.npz") as new, np.load(shipped / "cvae.npz") as old:
        assert sorted(new.files) == sorted(old.files)
        for key in old.files:
            _assert_close(new[key], old[key], f"cvae.npz:{key}")
    for name in ("cvae.json", "library.json"):
        _assert_close_tree(json.loads((retrained / name).read_text()), json.loads((shipped / name).read_text()), name)


# Training is deterministic on one machine (byte-identical files for a seed), but float rounding
# differs between CPUs (about 1e-14 in the weights, measured): across machines the files agree
# within 1e-9 relative to each array's scale.
REPRODUCIBLE_RTOL = 1e-9


def _assert_close(new, old, where: str) -> None:
    new, old = np.asarray(new), np.asarray(old)
    assert new.shape == old.shape and new.dtype.kind == old.dtype.kind, where
    if old.dtype.kind not in "fc":
        np.testing.assert_array_equal(new, old, err_msg=where)
        return
    scale = float(np.max(np.abs(old), initial=0.0))
    np.testing.assert_allclose(new, old, rtol=REPRODUCIBLE_RTOL, atol=REPRODUCIBLE_RTOL * scale, err_msg=where)


def _assert_close_tree(new, old, where: str) -> None:
    """Equal structure and strings; numbers within REPRODUCIBLE_RTOL."""
    if isinstance(old, dict):
        assert isinstance(new, dict) and new.keys() == old.keys(), where
        for key in old:
            _assert_close_tree(new[key], old[key], f"{where}.{key}")
    elif isinstance(old, list) and old and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in old):
        _assert_close(new, old, where)
    elif isinstance(old, list):
        assert isinstance(new, list) and len(new) == len(old), where
        for k, (a, b) in enumerate(zip(new, old)):
            _assert_close_tree(a, b, f"{where}[{k}]")
    elif isinstance(old, float):
        assert new == pytest.approx(old, rel=REPRODUCIBLE_RTOL, abs=1e-12), where
    else:
        assert new == old, where


@pytest.mark.parametrize("name", ["cvae", "vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"])
def test_every_shipped_synergy_has_one_interface_and_casadi_equals_numpy(ctx, training, name):
    _, train, conditions = training
    synergy = ctx.synergies[name]
    assert synergy.latent_dim == 2 and synergy.conditional == (name == "cvae")
    z = synergy.encode(train.positions_deg[:7], conditions[:7])
    assert z.shape == (7, 2)
    q = synergy.decode(z, conditions[:7])
    assert q.shape == (7, 9) and np.all(np.isfinite(q))
    symbolic = np.hstack([synergy.casadi_decoder(z=z[i], c=conditions[i])["q"].full() for i in range(7)]).T
    np.testing.assert_allclose(symbolic, q, atol=1e-9)
    # an unconditional model ignores c
    if not synergy.conditional:
        np.testing.assert_array_equal(synergy.decode(z, conditions[:7]), synergy.decode(z, np.zeros(4)))


@pytest.mark.parametrize("mapping", ["linear", "mlp", "rbf"])
def test_gplvm_export_equals_gpy(training, mapping):
    from planner.synergy.train_others import GplvmConfig, train_gplvm

    _, train, conditions = training
    synergy, model = train_gplvm(train.positions_deg[::4], 4, GplvmConfig(mapping=mapping, max_iters=20))
    x_std = (train.positions_deg[::4] - synergy.mean_deg) / synergy.std_deg
    np.testing.assert_allclose(synergy.encode(train.positions_deg[::4]), model.mapping.f(x_std), atol=1e-9)
    z = synergy.latent_points[:10] + 0.1
    np.testing.assert_allclose(synergy.decode(z), model.predict(z)[0] * synergy.std_deg + synergy.mean_deg, atol=1e-8)


def test_pca_export_equals_scikit_learn(training):
    from sklearn.decomposition import PCA

    from planner.synergy.train_others import train_pca

    _, train, _ = training
    synergy = train_pca(train.positions_deg, 4)
    reference = PCA(n_components=2, svd_solver="full").fit(train.positions_deg)
    np.testing.assert_allclose(synergy.encode(train.positions_deg, ()), reference.transform(train.positions_deg), atol=1e-9)
    z = reference.transform(train.positions_deg)
    np.testing.assert_allclose(synergy.decode(z, ()), reference.inverse_transform(z), atol=1e-9)


@pytest.mark.slow
def test_a_gplvm_is_the_same_model_whatever_blas_thread_count_the_machine_gives(training):
    """GPy's optimiser runs on OpenBLAS, whose default is a thread per core, and OpenBLAS threads
    only products above a size: on all 330 training grasps the RBF back constraint at d = 1 ended
    up to 6.4 latent units apart on 1 and 2 threads, so a seed did not give the same model on a
    machine with another core count. (Slow: about a minute; subsets never reach the threaded sizes.)"""
    from threadpoolctl import threadpool_limits

    from planner.synergy.train_others import GplvmConfig, train_gplvm

    _, train, _ = training
    models = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            models.append(train_gplvm(train.positions_deg, 4, GplvmConfig(mapping="rbf", latent_dim=1, max_iters=1000))[0])
    np.testing.assert_array_equal(models[0].latent_points, models[1].latent_points)
    np.testing.assert_array_equal(models[0].alpha, models[1].alpha)
