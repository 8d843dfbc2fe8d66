"""Paper 000's measures of a synergy space: reconstruction error and latent smoothness."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.synergy.exported import ExportedCVAE


@dataclass(frozen=True)
class Smoothness:
    grid_n: int
    mean_deg: float
    std_deg: float


def reconstruction_mse_deg2(model: ExportedCVAE, positions_deg: npt.ArrayLike, conditions: npt.ArrayLike) -> float:
    """Mean over grasps and motors of the squared error of decode(encode(x)), in deg^2."""
    x = np.asarray(positions_deg, dtype=np.float64)
    c = np.asarray(conditions, dtype=np.float64)
    recon = model.decode(model.encode(x, c), c)
    return float(np.mean((recon - x) ** 2))


def latent_box(model: ExportedCVAE, positions_deg: npt.ArrayLike, conditions: npt.ArrayLike) -> np.ndarray:
    """Per-axis [mean - std, mean + std] of the training encodings, shape (latent_dim, 2).

    Paper 000 does not give its grid's extent. One standard deviation of the encodings is
    [-1, 1] for a latent that follows its N(0, I) prior, and it is defined for any model
    (PCA's latent is in degrees), so models with differently scaled latents compare fairly.
    """
    z = model.encode(positions_deg, conditions)
    centre, spread = z.mean(axis=0), z.std(axis=0)
    return np.stack([centre - spread, centre + spread], axis=1)


def smoothness(
    model: ExportedCVAE, grid_n: int, box: npt.ArrayLike, conditions: npt.ArrayLike
) -> Smoothness:
    """Paper 000 Sect. 4: S(z1, z2) = ||d(z1) - d(z2)||_2 between neighbouring points of an
    N x N grid, over every condition given; mean and standard deviation in degrees.

    The grid spans ``box`` (see latent_box). Neighbours are the horizontal
    and vertical pairs: 2 N (N - 1) per condition. Only 2-D latents.
    """
    box = np.asarray(box, dtype=np.float64)
    if box.shape != (2, 2):
        raise ValueError("smoothness is defined on a 2-D latent grid")
    axes = [np.linspace(box[k, 0], box[k, 1], grid_n) for k in range(2)]
    zz = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    distances = []
    for c in np.unique(np.asarray(conditions, dtype=np.float64), axis=0):
        q = model.decode(zz, c).reshape(grid_n, grid_n, -1)
        distances.append(np.linalg.norm(np.diff(q, axis=0), axis=-1).ravel())
        distances.append(np.linalg.norm(np.diff(q, axis=1), axis=-1).ravel())
    d = np.concatenate(distances)
    return Smoothness(grid_n, float(d.mean()), float(d.std()))
