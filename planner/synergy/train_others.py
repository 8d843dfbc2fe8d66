"""The comparison models of paper 000 Sect. 5 besides the (C)VAE/AE: PCA (scikit-learn) and
back-constrained GPLVMs (GPy) with linear, MLP and RBF back constraints. Training only; the
planner evaluates their exports (planner.synergy.exported / planner.synergy.gp)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.synergy.exported import MlpSynergy
from planner.synergy.gp import GpSynergy
from planner.synergy.mlp import Mlp


def train_pca(positions_deg: npt.ArrayLike, condition_dim: int, latent_dim: int = 2) -> MlpSynergy:
    """PCA on the raw angles (degrees), as eigengrasps are usually taken; exported as one affine
    layer each way, so it shares the MLP evaluators and their CasADi form."""
    from sklearn.decomposition import PCA

    x = np.asarray(positions_deg, dtype=np.float64)
    pca = PCA(n_components=latent_dim, svd_solver="full").fit(x)
    components = pca.components_  # (latent_dim, n_motors)
    mean = pca.mean_
    n_motors = x.shape[1]
    info = {
        "kind": "pca",
        "architecture": {"latent_dim": latent_dim, "condition_dim": condition_dim, "conditional": False, "n_motors": n_motors},
        "training": {"library": "scikit-learn PCA", "explained_variance_ratio": pca.explained_variance_ratio_.tolist()},
    }
    return MlpSynergy(
        name="pca",
        encoder=Mlp((components.copy(),), (-(components @ mean),)),
        decoder=Mlp((components.T.copy(),), (mean.copy(),)),
        mean_deg=np.zeros(n_motors),
        std_deg=np.ones(n_motors),
        latent_dim=latent_dim,
        condition_dim=condition_dim,
        info=info,
        conditional=False,
    )


@dataclass(frozen=True)
class GplvmConfig:
    mapping: str = "mlp"  # "linear" | "mlp" | "rbf"
    latent_dim: int = 2
    max_iters: int = 1000
    mlp_hidden: int = 10  # GPy's default back-constraint MLP
    seed: int = 0


def train_gplvm(positions_deg: npt.ArrayLike, condition_dim: int, config: GplvmConfig) -> GpSynergy:
    import GPy
    from threadpoolctl import threadpool_limits

    x_deg = np.asarray(positions_deg, dtype=np.float64)
    mean_deg, std_deg = x_deg.mean(axis=0), x_deg.std(axis=0)
    y = (x_deg - mean_deg) / std_deg
    n_motors, d = y.shape[1], config.latent_dim
    # GPy draws its initial mapping weights from numpy's global generator.
    np.random.seed(config.seed)
    if config.mapping == "linear":
        mapping = GPy.mappings.Linear(n_motors, d)
    elif config.mapping == "mlp":
        mapping = GPy.mappings.MLP(n_motors, d, hidden_dim=config.mlp_hidden)
    elif config.mapping == "rbf":
        mapping = GPy.mappings.Kernel(n_motors, d, y.copy(), GPy.kern.RBF(n_motors, lengthscale=np.sqrt(n_motors)))
    else:
        raise ValueError(f"unknown back constraint {config.mapping!r}")
    kernel = GPy.kern.RBF(d, ARD=True) + GPy.kern.Bias(d)
    model = GPy.models.BCGPLVM(y, d, kernel=kernel, mapping=mapping)
    # One BLAS thread: with OpenBLAS's default (one per core) the optimiser's result depended on
    # the machine's core count (the same seed on 1 and 2 threads: the RBF back constraint at d = 1
    # on all 330 iCub training grasps ended up to 6.4 latent units apart), and on this 2-core
    # machine one thread is also 3x faster (14.5 s against 43 s for that model).
    with threadpool_limits(limits=1, user_api="blas"):
        model.optimize(max_iters=config.max_iters, messages=False)

    rbf, bias = model.kern.parts
    if config.mapping == "linear":
        arrays = {"A": np.array(mapping.A)}
    elif config.mapping == "mlp":
        arrays = {k: np.array(getattr(mapping, k)) for k in ("W1", "b1", "W2", "b2")}
    else:
        arrays = {
            "A": np.array(mapping.A),
            "Z": np.array(mapping.Z),
            "variance": np.array(float(mapping.kern.variance[0])),
            "lengthscale": np.broadcast_to(np.array(mapping.kern.lengthscale, dtype=np.float64), (n_motors,)).copy(),
        }
    info = {
        "kind": f"gplvm_{config.mapping}",
        "architecture": {"latent_dim": d, "condition_dim": condition_dim, "conditional": False, "mapping": config.mapping,
                         "kernel": "ARD RBF + bias", "n_motors": n_motors},
        "training": {"library": f"GPy {GPy.__version__} BCGPLVM", "max_iters": config.max_iters, "seed": config.seed,
                     "log_likelihood": float(model.log_likelihood())},
    }
    return GpSynergy(
        name=f"gplvm_{config.mapping}",
        latent_points=np.array(model.X),
        alpha=np.array(model.posterior.woodbury_vector),
        rbf_variance=float(rbf.variance[0]),
        rbf_lengthscale=np.array(rbf.lengthscale, dtype=np.float64),
        bias_variance=float(bias.variance[0]),
        mapping=config.mapping,
        mapping_arrays=arrays,
        mean_deg=mean_deg,
        std_deg=std_deg,
        condition_dim=condition_dim,
        info=info,
    ), model
