"""The trained CVAE as the planner evaluates it: numpy for the hot path, CasADi for derivatives.

Files in models/<hand>/ written by ``python -m planner.train``:
  cvae.npz   encoder/decoder weights and the joint-angle normalisation
  cvae.json  architecture, training config, data hash and metrics
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import casadi
import numpy as np
import numpy.typing as npt

from planner.errors import ModelNotFound
from planner.synergy.mlp import Mlp


@dataclass(frozen=True)
class ExportedCVAE:
    """Encoder q(z|x,c) (its mean) and decoder p(x|z,c) (its mean) on standardised angles."""

    name: str
    encoder: Mlp  # [x_std, c] -> [mu, logvar]
    decoder: Mlp  # [z, c] -> x_std
    mean_deg: np.ndarray  # shape (n_motors,)
    std_deg: np.ndarray  # shape (n_motors,)
    latent_dim: int
    condition_dim: int
    info: dict  # the cvae.json contents

    conditional: bool = True

    def encode(self, positions_deg: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray:
        """Posterior mean z for postures (n_motors,) or (batch, n_motors) and condition(s)."""
        x = (np.asarray(positions_deg, dtype=np.float64) - self.mean_deg) / self.std_deg
        c = np.broadcast_to(np.asarray(condition, dtype=np.float64), x.shape[:-1] + (self.condition_dim,))
        return self.encoder(np.concatenate([x, c], axis=-1))[..., : self.latent_dim]

    def decode(self, latent: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray:
        """Postures in degrees for z (latent_dim,) or (batch, latent_dim)."""
        z = np.asarray(latent, dtype=np.float64)
        c = np.broadcast_to(np.asarray(condition, dtype=np.float64), z.shape[:-1] + (self.condition_dim,))
        return self.decoder(np.concatenate([z, c], axis=-1)) * self.std_deg + self.mean_deg

    @cached_property
    def casadi_decoder(self) -> casadi.Function:
        """decode(z, c) -> q in degrees, symbolic so CasADi gives exact Jacobians dq/dz."""
        z = casadi.SX.sym("z", self.latent_dim)
        c = casadi.SX.sym("c", self.condition_dim)
        x_std = self.decoder.symbolic(casadi.vertcat(z, c))
        q = x_std * casadi.DM(self.std_deg) + casadi.DM(self.mean_deg)
        return casadi.Function("decode", [z, c], [q], ["z", "c"], ["q"])

    def save(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {
            **self.encoder.to_npz_dict("encoder"),
            **self.decoder.to_npz_dict("decoder"),
            "mean_deg": self.mean_deg,
            "std_deg": self.std_deg,
        }
        np.savez(folder / f"{self.name}.npz", **arrays)
        (folder / f"{self.name}.json").write_text(json.dumps(self.info, indent=2, sort_keys=True) + "\n")


def load_synergy(models_dir: Path, hand_name: str, name: str = "cvae") -> ExportedCVAE:
    folder = models_dir / hand_name
    weights_path, info_path = folder / f"{name}.npz", folder / f"{name}.json"
    if not weights_path.is_file() or not info_path.is_file():
        raise ModelNotFound(
            f"no trained {name!r} synergy for hand {hand_name!r} in {folder}; "
            f"run: python -m planner.train --hand {hand_name}"
        )
    info = json.loads(info_path.read_text())
    with np.load(weights_path) as f:
        arrays = {k: f[k] for k in f.files}
    return ExportedCVAE(
        name=name,
        encoder=Mlp.from_npz(arrays, "encoder"),
        decoder=Mlp.from_npz(arrays, "decoder"),
        mean_deg=arrays["mean_deg"],
        std_deg=arrays["std_deg"],
        latent_dim=int(info["architecture"]["latent_dim"]),
        condition_dim=int(info["architecture"]["condition_dim"]),
        info=info,
    )
