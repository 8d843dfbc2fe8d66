"""Trained synergies as the planner evaluates them: numpy for the hot path, CasADi for derivatives.

Files in models/<hand>/ written by ``python -m planner.train``, for each model NAME:
  NAME.npz   weights and the joint-angle normalisation
  NAME.json  kind, architecture, training config, data hash and metrics

Every synergy has the same interface (the Synergy protocol): encode(x, c), decode(z, c) and a
CasADi decode(z, c) -> q. Unconditional models (PCA, AE, VAE, GPLVM) take c and ignore it, so a
planner needs no special case.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Protocol

import casadi
import numpy as np
import numpy.typing as npt

from planner.errors import ModelNotFound
from planner.synergy.mlp import Mlp

# Every synergy ``python -m planner.train`` trains, in the order DescribeHand lists them: the
# CVAE of paper 000 (required) and its comparison models (served when trained).
SYNERGY_NAMES = ("cvae", "vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf")


class Synergy(Protocol):
    name: str
    latent_dim: int
    condition_dim: int
    conditional: bool
    info: dict

    def encode(self, positions_deg: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray: ...

    def decode(self, latent: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray: ...

    @property
    def casadi_decoder(self) -> casadi.Function: ...


@dataclass(frozen=True)
class MlpSynergy:
    """Encoder (its mean) and decoder networks on standardised angles: CVAE, VAE, AE, and PCA
    (one affine layer each way). ``conditional`` says whether c enters the networks."""

    name: str
    encoder: Mlp  # [x_std, c] -> [mu, logvar]
    decoder: Mlp  # [z, c] -> x_std
    mean_deg: np.ndarray  # shape (n_motors,)
    std_deg: np.ndarray  # shape (n_motors,)
    latent_dim: int
    condition_dim: int
    info: dict  # the NAME.json contents
    conditional: bool = True
    # The linear-label decoder (issue 11): x_std = decoder([z, shape]) + size * shape @ size_direction,
    # so the size label moves every posture of a shape the same way (None: the label is one of the
    # decoder network's inputs, as in paper 000). Shape (n_shapes, n_motors), standardised units.
    size_direction: np.ndarray | None = None

    def _with_condition(self, values: np.ndarray, condition: npt.ArrayLike) -> np.ndarray:
        if not self.conditional:
            return values
        c = np.broadcast_to(np.asarray(condition, dtype=np.float64), values.shape[:-1] + (self.condition_dim,))
        return np.concatenate([values, c], axis=-1)

    def _decoder_input(self, z: np.ndarray, condition: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray | float]:
        """The decoder network's input for z and condition(s), and the shift (standardised) added
        to its output: the linear-label decoder's size * shape @ size_direction, else 0."""
        if self.size_direction is None:
            return self._with_condition(z, condition), 0.0
        c = np.broadcast_to(np.asarray(condition, dtype=np.float64), z.shape[:-1] + (self.condition_dim,))
        shape = c[..., 1:]
        return np.concatenate([z, shape], axis=-1), c[..., :1] * (shape @ self.size_direction)

    def _decoded_std(self, z: np.ndarray, condition: npt.ArrayLike) -> np.ndarray:
        inputs, shift = self._decoder_input(z, condition)
        return self.decoder(inputs) + shift

    def decode_with_tangents(self, latent: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray:
        """Postures in degrees and their derivatives in z for latent (batch, latent_dim) under
        condition(s): (1 + latent_dim, batch, n_motors), the postures first (Mlp.with_tangents)."""
        inputs, shift = self._decoder_input(np.asarray(latent, dtype=np.float64), condition)
        stack = self.decoder.with_tangents(inputs, self.latent_dim)
        stack[0] += shift
        stack *= self.std_deg
        stack[0] += self.mean_deg
        return stack

    def encode(self, positions_deg: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray:
        """Posterior mean z for postures (n_motors,) or (batch, n_motors) and condition(s)."""
        x = (np.asarray(positions_deg, dtype=np.float64) - self.mean_deg) / self.std_deg
        return self.encoder(self._with_condition(x, condition))[..., : self.latent_dim]

    def decode(self, latent: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray:
        """Postures in degrees for z (latent_dim,) or (batch, latent_dim)."""
        z = np.asarray(latent, dtype=np.float64)
        return self._decoded_std(z, condition) * self.std_deg + self.mean_deg

    @cached_property
    def casadi_decoder(self) -> casadi.Function:
        """decode(z, c) -> q in degrees, symbolic so CasADi gives exact Jacobians dq/dz."""
        z = casadi.SX.sym("z", self.latent_dim)
        c = casadi.SX.sym("c", self.condition_dim)
        if self.size_direction is None:
            x_std = self.decoder.symbolic(casadi.vertcat(z, c) if self.conditional else z)
        else:
            shape = c[1:]
            x_std = self.decoder.symbolic(casadi.vertcat(z, shape)) + c[0] * casadi.mtimes(casadi.DM(self.size_direction.T), shape)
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
        if self.size_direction is not None:
            arrays["size_direction"] = self.size_direction
        np.savez(folder / f"{self.name}.npz", **arrays)
        (folder / f"{self.name}.json").write_text(json.dumps(self.info, indent=2, sort_keys=True) + "\n")


# The CVAE is the MLP synergy with a condition; the name stays for readers of paper 000.
ExportedCVAE = MlpSynergy


def load_synergy(models_dir: Path, hand_name: str, name: str = "cvae") -> Synergy:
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
    if info["kind"].startswith("gplvm"):
        from planner.synergy.gp import GpSynergy

        return GpSynergy.from_arrays(name, arrays, info)
    return MlpSynergy(
        name=name,
        encoder=Mlp.from_npz(arrays, "encoder"),
        decoder=Mlp.from_npz(arrays, "decoder"),
        mean_deg=arrays["mean_deg"],
        std_deg=arrays["std_deg"],
        latent_dim=int(info["architecture"]["latent_dim"]),
        condition_dim=int(info["architecture"]["condition_dim"]),
        info=info,
        conditional=bool(info["architecture"].get("conditional", True)),
        size_direction=arrays.get("size_direction"),
    )
