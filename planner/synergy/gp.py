"""A back-constrained GPLVM as the planner evaluates it (no GPy at run time).

Decoder: the GP posterior mean, q(z) = k(z, Z) alpha (Z the learned latent points, alpha GPy's
Woodbury vector, k = ARD RBF + bias). Encoder: the back constraint z = g(x) the GPLVM was
trained with (paper 000 Sect. 5): linear, MLP (tanh), or an RBF-kernel mapping.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi
import numpy as np
import numpy.typing as npt


def _rbf(a: np.ndarray, b: np.ndarray, variance: float, lengthscale: np.ndarray) -> np.ndarray:
    d = (a[..., :, None, :] - b[None, :, :]) / lengthscale
    return variance * np.exp(-0.5 * np.sum(d * d, axis=-1))


@dataclass(frozen=True)
class GpSynergy:
    name: str
    latent_points: np.ndarray  # Z, shape (n, latent_dim)
    alpha: np.ndarray  # shape (n, n_motors), on standardised angles
    rbf_variance: float
    rbf_lengthscale: np.ndarray  # shape (latent_dim,)
    bias_variance: float
    mapping: str  # "linear" | "mlp" | "rbf"
    mapping_arrays: dict[str, np.ndarray]
    mean_deg: np.ndarray
    std_deg: np.ndarray
    condition_dim: int
    info: dict
    conditional: bool = False

    @property
    def latent_dim(self) -> int:
        return self.latent_points.shape[1]

    def encode(self, positions_deg: npt.ArrayLike, condition: npt.ArrayLike = ()) -> np.ndarray:
        x = (np.asarray(positions_deg, dtype=np.float64) - self.mean_deg) / self.std_deg
        m = self.mapping_arrays
        if self.mapping == "linear":
            return x @ m["A"]
        if self.mapping == "mlp":
            return np.tanh(x @ m["W1"] + m["b1"]) @ m["W2"] + m["b2"]
        k = _rbf(np.atleast_2d(x), m["Z"], float(m["variance"]), m["lengthscale"]) @ m["A"]
        return k.reshape(x.shape[:-1] + (self.latent_dim,))

    def decode(self, latent: npt.ArrayLike, condition: npt.ArrayLike = ()) -> np.ndarray:
        z = np.asarray(latent, dtype=np.float64)
        k = _rbf(np.atleast_2d(z), self.latent_points, self.rbf_variance, self.rbf_lengthscale) + self.bias_variance
        x = (k @ self.alpha).reshape(z.shape[:-1] + (self.alpha.shape[1],))
        return x * self.std_deg + self.mean_deg

    @cached_property
    def casadi_decoder(self) -> casadi.Function:
        z = casadi.SX.sym("z", self.latent_dim)
        c = casadi.SX.sym("c", self.condition_dim)
        diff = (casadi.repmat(z.T, self.latent_points.shape[0], 1) - casadi.DM(self.latent_points)) / casadi.repmat(
            casadi.DM(self.rbf_lengthscale).T, self.latent_points.shape[0], 1
        )
        k = self.rbf_variance * casadi.exp(-0.5 * casadi.sum2(diff * diff)) + self.bias_variance
        q = casadi.mtimes(casadi.DM(self.alpha).T, k) * casadi.DM(self.std_deg) + casadi.DM(self.mean_deg)
        return casadi.Function("decode", [z, c], [q], ["z", "c"], ["q"])

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "latent_points": self.latent_points,
            "alpha": self.alpha,
            "rbf_variance": np.array(self.rbf_variance),
            "rbf_lengthscale": self.rbf_lengthscale,
            "bias_variance": np.array(self.bias_variance),
            "mean_deg": self.mean_deg,
            "std_deg": self.std_deg,
            **{f"mapping.{k}": v for k, v in self.mapping_arrays.items()},
        }

    @classmethod
    def from_arrays(cls, name: str, arrays: dict[str, np.ndarray], info: dict) -> "GpSynergy":
        return cls(
            name=name,
            latent_points=arrays["latent_points"],
            alpha=arrays["alpha"],
            rbf_variance=float(arrays["rbf_variance"]),
            rbf_lengthscale=arrays["rbf_lengthscale"],
            bias_variance=float(arrays["bias_variance"]),
            mapping=info["architecture"]["mapping"],
            mapping_arrays={k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith("mapping.")},
            mean_deg=arrays["mean_deg"],
            std_deg=arrays["std_deg"],
            condition_dim=int(info["architecture"]["condition_dim"]),
            info=info,
        )

    def save(self, folder) -> None:
        import json

        folder.mkdir(parents=True, exist_ok=True)
        np.savez(folder / f"{self.name}.npz", **self.arrays())
        (folder / f"{self.name}.json").write_text(json.dumps(self.info, indent=2, sort_keys=True) + "\n")
