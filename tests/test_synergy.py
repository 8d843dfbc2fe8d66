"""The CVAE: training is deterministic, the export equals torch, the shipped files are consistent."""

from __future__ import annotations

import casadi
import numpy as np
import pytest

from planner.data import conditions_of, load_grasp_data, training_subset
from planner.hands import load_hand
from planner.synergy.exported import load_synergy
from planner.synergy.evaluate import latent_box, reconstruction_mse_deg2, smoothness
from planner.synergy.train_cvae import CvaeConfig, torch_decode, train_cvae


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


def test_exported_decoder_numpy_and_casadi_equal_torch(training):
    _, train, conditions = training
    exported, net, _ = train_cvae(train.positions_deg, conditions, CvaeConfig(epochs=100))
    rng = np.random.default_rng(0)
    z = rng.normal(size=(20, 2)) * 1.5
    c = conditions[rng.integers(0, len(conditions), size=20)]
    reference = np.vstack([torch_decode(net, exported, z[i], c[i]) for i in range(20)])
    np.testing.assert_allclose(exported.decode(z, c), reference, atol=1e-6, rtol=0)
    symbolic = np.hstack([exported.casadi_decoder(z=z[i], c=c[i])["q"].full() for i in range(20)]).T
    np.testing.assert_allclose(symbolic, reference, atol=1e-6, rtol=0)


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


def test_shipped_model_names_the_data_it_saw_and_its_metrics_recompute(ctx, training):
    hand, train, conditions = training
    synergy = load_synergy(ctx.models_dir, "icub")
    assert synergy.info["data"]["n_training"] == 330
    assert len(synergy.info["data"]["sha256"]) == 64
    metrics = synergy.info["metrics"]
    mse = reconstruction_mse_deg2(synergy, train.positions_deg, conditions)
    assert mse == pytest.approx(metrics["reconstruction_mse_deg2"], rel=1e-9)
    box = latent_box(synergy, train.positions_deg, conditions)
    s15 = smoothness(synergy, 15, box, conditions)
    assert s15.mean_deg == pytest.approx(metrics["smoothness_deg"]["15"]["mean"], rel=1e-9)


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
    """The committed models/icub/ is exactly what `python -m planner.train` writes for seed 0."""
    import subprocess
    import sys

    from planner.hands import REPO_ROOT

    subprocess.run(
        [sys.executable, "-m", "planner.train", "--hand", "icub", "--only", "cvae", "--models", str(tmp_path)],
        check=True, cwd=REPO_ROOT, capture_output=True, timeout=300,
    )
    for name in ("cvae.npz", "cvae.json", "library.json"):
        assert (tmp_path / "icub" / name).read_bytes() == (ctx.models_dir / "icub" / name).read_bytes(), name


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
