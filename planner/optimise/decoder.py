"""CasADi functions of the decoder, built once per synergy and cached.

The decoder is small (2 -> 64 -> 64 -> 9 tanh MLP). The SQP's batch of all waypoints' postures
and exact Jacobians runs in numpy for an MLP synergy (forward mode, decode_with_tangents) and as a
mapped CasADi graph for the others (the GPLVMs); IPOPT's NLP takes the same decoder as an MX
graph (decode_graph, faded_graph). Building a graph and its Function costs milliseconds, so they
are built once per synergy (and per number of waypoints) and cached.
"""

from __future__ import annotations

import threading
import weakref
from typing import NamedTuple

import casadi
import numpy as np
import numpy.typing as npt

from planner.anchor import faded
from planner.compiled import ThreadCalls
from planner.synergy.exported import Synergy as ExportedCVAE


class DecodedBatch(NamedTuple):
    positions_deg: np.ndarray  # (m, n_motors)
    jacobians_deg_per_latent: np.ndarray  # (m, n_motors, latent_dim): d q_i / d z_i


class DecoderFunctions:
    """decode(z, c) -> q and decode_with_jacobian(z, c) -> (q, dq_dz), scalar and mapped over m waypoints."""

    def __init__(self, synergy: ExportedCVAE) -> None:
        self.latent_dim = synergy.latent_dim
        self.condition_dim = synergy.condition_dim
        self.decode: casadi.Function = synergy.casadi_decoder
        z = casadi.SX.sym("z", synergy.latent_dim)
        c = casadi.SX.sym("c", synergy.condition_dim)
        q = self.decode(z, c)
        self.n_motors = int(q.shape[0])
        self.decode_with_jacobian = casadi.Function(
            "decode_with_jacobian", [z, c], [q, casadi.jacobian(q, z)], ["z", "c"], ["q", "dq_dz"]
        )
        # MLP synergies (CVAE, VAE, AE, PCA) get a hand-built batched graph from their weights;
        # any other synergy (the GPLVMs) maps its own CasADi decoder over the waypoints.
        self._mlp = getattr(synergy, "decoder", None)
        self._conditional = bool(synergy.conditional)
        self._size_direction = getattr(synergy, "size_direction", None)
        self._std_deg = np.asarray(getattr(synergy, "std_deg", np.ones(self.n_motors)), dtype=np.float64)
        self._mean_deg = np.asarray(getattr(synergy, "mean_deg", np.zeros(self.n_motors)), dtype=np.float64)
        self._tangents = getattr(synergy, "decode_with_tangents", None)  # MLP synergies: the SQP's batch in numpy
        # The prior term measures z in units of the training encodings' spread around their
        # centre: N(0, I) for the (C)VAE, and the same idea for models whose latent is in other
        # units (PCA's is in degrees, where a raw ||z||^2 would swamp every other term).
        box = np.asarray(synergy.info.get("metrics", {}).get("latent_box", [[-1.0, 1.0]] * self.latent_dim), dtype=np.float64)
        self.prior_centre = box.mean(axis=1)
        self.prior_scale = np.maximum(0.5 * (box[:, 1] - box[:, 0]), 1e-9)
        self._mapped: dict[tuple[int, bool], casadi.Function] = {}  # (m, fade_in)
        # per thread: a BufferedCall of each mapped function (the batch of a synergy other than an
        # MLP, whose batch is numpy's: _mlp_batch). Not compiled C: CasADi's generated
        # code for the dense layers (its sparse matrix product) ran slower than its virtual
        # machine, 0.49 against 0.40 ms for 9 waypoints faded (the layers are the cost, not the calls).
        self._calls = ThreadCalls()
        self._lock = threading.Lock()

    def mapped(self, m: int, fade_in: bool = False) -> casadi.Function:
        """decode_batch(Z, c) -> Y for Z (latent_dim, m), c (condition_dim, 1); Y (n_motors (1 +
        latent_dim), m) stacks Q and dQ/dz_0 .. dQ/dz_{d-1} (one output: each converted to numpy
        costs about 25 us). fade_in: decode_faded(Z, c, c_plain, w) with w (1, m), the waypoints'
        blend Q_plain + w (Q - Q_plain) and its derivatives, both decodes in the one call.

        An MX graph on the whole batch: each layer is one dense (64 x m) product, and because
        waypoint i's posture depends on z_i only, the Jacobian's d blocks per waypoint come from
        d forward directional derivatives seeded on one latent coordinate of every waypoint at
        once (casadi.jtimes). Five to seven times faster than an SX map of the per-waypoint
        Jacobian (0.26 ms against 1.9 ms for 9 waypoints on the 2-core machine); the faded call
        0.42 ms against 0.86 ms for two plain ones and their blend in numpy.
        """
        with self._lock:
            function = self._mapped.get((m, fade_in))
            if function is None:
                function = self._build_batch(m, fade_in)
                self._mapped[(m, fade_in)] = function
            return function

    def decode_graph(self, z: casadi.MX, c: casadi.MX) -> casadi.MX:
        """Q (n_motors, m) for Z (latent_dim, m) under one condition c (condition_dim, 1), as an MX
        graph: an MLP synergy's dense layers on the whole batch, any other's decoder mapped."""
        m = int(z.shape[1])
        if self._mlp is None:
            return self.decode.map(m)(z, casadi.repmat(c, 1, m))
        network_c = c if self._size_direction is None else c[1:]
        h = casadi.vertcat(z, casadi.repmat(network_c, 1, m)) if self._conditional else z
        last = len(self._mlp.weights) - 1
        for k, (w, b) in enumerate(zip(self._mlp.weights, self._mlp.biases)):
            h = casadi.mtimes(casadi.DM(w), h) + casadi.repmat(casadi.DM(b), 1, m)
            if k < last:
                h = casadi.tanh(h)
        if self._size_direction is not None:  # the linear-label decoder: one shift for the batch
            h = h + casadi.repmat(c[0] * casadi.mtimes(casadi.DM(self._size_direction.T), c[1:]), 1, m)
        return h * casadi.repmat(casadi.DM(self._std_deg), 1, m) + casadi.repmat(casadi.DM(self._mean_deg), 1, m)

    def faded_graph(self, z: casadi.MX, c: casadi.MX, plain_c: casadi.MX, fade: casadi.MX) -> casadi.MX:
        """Q (n_motors, m) decoded at ``plain_c`` with the firmer ``c`` faded in by ``fade`` (1, m):
        the anchored plan's interior (planner/anchor.py), as an MX graph."""
        plain = self.decode_graph(z, plain_c)
        return faded(plain, self.decode_graph(z, c), casadi.repmat(fade, self.n_motors, 1))

    def _build_batch(self, m: int, fade_in: bool) -> casadi.Function:
        z = casadi.MX.sym("z", self.latent_dim, m)
        c = casadi.MX.sym("c", self.condition_dim)
        inputs, names = [z, c], ["z", "c"]
        if fade_in:
            plain_c, fade = casadi.MX.sym("c_plain", self.condition_dim), casadi.MX.sym("fade", 1, m)
            q = self.faded_graph(z, c, plain_c, fade)
            inputs, names = [*inputs, plain_c, fade], [*names, "c_plain", "fade"]
        else:
            q = self.decode_graph(z, c)
        derivatives = []
        for j in range(self.latent_dim):
            seed = np.zeros((self.latent_dim, m))
            seed[j] = 1.0
            derivatives.append(casadi.jtimes(q, z, casadi.DM(seed)))
        return casadi.Function("decode_faded" if fade_in else "decode_batch", inputs, [casadi.vertcat(q, *derivatives)], names, ["q_dq_dz"])

    def batch(
        self,
        latent: npt.ArrayLike,
        condition: npt.ArrayLike,
        plain_condition: npt.ArrayLike | None = None,
        fade: npt.ArrayLike | None = None,
    ) -> DecodedBatch:
        """Positions and exact Jacobians for latent (m, latent_dim) under one condition; with
        ``plain_condition`` and ``fade`` (m,), the blend plain + fade (firm - plain) of the two."""
        z = np.asarray(latent, dtype=np.float64)
        m = z.shape[0]
        c = np.asarray(condition, dtype=np.float64)
        if self._tangents is not None:
            return self._mlp_batch(z, c, plain_condition, fade)
        call = self._calls.get((m, plain_condition is not None), self.mapped(m, plain_condition is not None))
        if plain_condition is None:
            (stacked,) = call(z.T, c)
        else:
            (stacked,) = call(z.T, c, np.asarray(plain_condition, dtype=np.float64), np.asarray(fade, dtype=np.float64).reshape(1, m))
        blocks = np.asarray(stacked).reshape(1 + self.latent_dim, self.n_motors, m)
        positions = blocks[0].T
        jacobians = np.moveaxis(blocks[1:], 0, -1).transpose(1, 0, 2)  # (m, n_motors, d)
        return DecodedBatch(np.ascontiguousarray(positions), np.ascontiguousarray(jacobians))

    def _mlp_batch(self, z: np.ndarray, c: np.ndarray, plain_condition: npt.ArrayLike | None, fade: npt.ArrayLike | None) -> DecodedBatch:
        """batch() of an MLP synergy in numpy: both conditions' postures and latent Jacobians in
        one forward-mode pass (decode_with_tangents), 0.14 ms for 9 waypoints faded against 0.49 ms
        for the MX graph in CasADi's virtual machine (the same values to 3e-14 deg)."""
        m = z.shape[0]
        if plain_condition is None:
            stack = self._tangents(z, c)
        else:
            conditions = np.empty((2 * m, c.size))
            conditions[:m], conditions[m:] = c, plain_condition
            both = self._tangents(np.concatenate([z, z]), conditions)
            stack = faded(both[:, m:], both[:, :m], np.asarray(fade, dtype=np.float64)[:, None])
        return DecodedBatch(stack[0], stack[1:].transpose(1, 2, 0).copy())


class _Cache:
    """Per-synergy DecoderFunctions, dropped when the synergy is garbage collected.

    ExportedCVAE holds numpy arrays and so is not hashable; the cache keys on id() and a
    weakref.finalize removes the entry before that id can be reused.
    """

    def __init__(self) -> None:
        self._entries: dict[int, DecoderFunctions] = {}
        self._lock = threading.Lock()

    def get(self, synergy: ExportedCVAE) -> DecoderFunctions:
        key = id(synergy)
        with self._lock:
            functions = self._entries.get(key)
            if functions is None:
                functions = DecoderFunctions(synergy)
                self._entries[key] = functions
                weakref.finalize(synergy, self._entries.pop, key, None)
            return functions


_CACHE = _Cache()


def decoder_functions(synergy: ExportedCVAE) -> DecoderFunctions:
    """The cached CasADi functions of ``synergy`` (built on first use)."""
    return _CACHE.get(synergy)
