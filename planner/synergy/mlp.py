"""A tanh multilayer perceptron evaluated with numpy or built as a CasADi expression.

Both evaluators read the same exported weights, so the optimiser's symbolic decoder and the
planner's numeric one cannot disagree (tests/test_synergy.py checks them against torch).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi
import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Mlp:
    """y = W_L tanh(... tanh(W_1 x + b_1) ...) + b_L; weights[k] has shape (out_k, in_k)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]

    @property
    def n_in(self) -> int:
        return self.weights[0].shape[1]

    @property
    def n_out(self) -> int:
        return self.weights[-1].shape[0]

    def __call__(self, x: npt.ArrayLike) -> np.ndarray:
        """x shape (n_in,) or (batch, n_in) -> (n_out,) or (batch, n_out)."""
        h = np.asarray(x, dtype=np.float64)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self._transposed, self.biases)):
            h = h @ w
            h += b
            if k < last:
                np.tanh(h, out=h)
        return h

    def with_tangents(self, x: npt.ArrayLike, n_seeds: int) -> np.ndarray:
        """The map and its derivatives in the first ``n_seeds`` inputs at a batch x (batch, n_in):
        (1 + n_seeds, batch, n_out), the values first, then d y / d x_j for each j < n_seeds.

        Forward mode, the values and every tangent stacked into one matrix product per layer (the
        optimiser's decoder: 18 postures and their latent Jacobians in one pass; at these sizes
        each numpy call costs more than its arithmetic, so the weights are transposed once and
        each layer is one 2-D product written in place)."""
        x = np.asarray(x, dtype=np.float64)
        transposed = self._transposed
        h = x @ transposed[0]
        h += self.biases[0]
        first = transposed[0][:n_seeds]  # (n_seeds, width): d (W x + b) / d x_j
        last = len(self.weights) - 1
        if last == 0:
            return np.concatenate([h[None], np.broadcast_to(first[:, None, :], (n_seeds, *h.shape))])
        stack = np.empty((1 + n_seeds, *h.shape))
        values = stack[0]
        np.tanh(h, out=values)
        slope = 1.0 - values * values
        np.multiply(first[:, None, :], slope, out=stack[1:])
        for k in range(1, last + 1):
            stack = (stack.reshape(-1, stack.shape[-1]) @ transposed[k]).reshape(1 + n_seeds, h.shape[0], -1)
            values = stack[0]
            values += self.biases[k]
            if k < last:
                np.tanh(values, out=values)
                stack[1:] *= 1.0 - values * values
        return stack

    @functools.cached_property
    def _transposed(self) -> tuple[np.ndarray, ...]:
        """The weights transposed, contiguous (with_tangents' right-hand factors)."""
        return tuple(np.ascontiguousarray(w.T) for w in self.weights)

    def symbolic(self, x: casadi.SX) -> casadi.SX:
        """The same map on a CasADi column vector of length n_in."""
        h = x
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = casadi.mtimes(casadi.DM(w), h) + casadi.DM(b)
            if k < last:
                h = casadi.tanh(h)
        return h

    def to_npz_dict(self, prefix: str) -> dict[str, np.ndarray]:
        out = {}
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"{prefix}.{k}.weight"] = w
            out[f"{prefix}.{k}.bias"] = b
        return out

    @classmethod
    def from_npz(cls, arrays: dict[str, np.ndarray], prefix: str) -> "Mlp":
        weights, biases = [], []
        k = 0
        while f"{prefix}.{k}.weight" in arrays:
            weights.append(np.array(arrays[f"{prefix}.{k}.weight"], dtype=np.float64))
            biases.append(np.array(arrays[f"{prefix}.{k}.bias"], dtype=np.float64))
            k += 1
        if not weights:
            raise KeyError(f"no layers named {prefix}.* in the weights file")
        return cls(tuple(weights), tuple(biases))
