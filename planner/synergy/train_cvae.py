"""Train the conditional VAE of paper 000 (and its unconditional VAE and AE siblings) in
PyTorch and export them for the planner.

The only module that imports torch. Training runs in float64 on one thread so that a seed gives
the same weights bit for bit on any machine of this kind, and the exported numpy/CasADi decoder
matches torch to ~1e-12.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from planner.synergy.exported import MlpSynergy
from planner.synergy.mlp import Mlp


@dataclass(frozen=True)
class CvaeConfig:
    latent_dim: int = 2  # paper 000 Sect. 5: two synergies, comparable with earlier work
    hidden: tuple[int, ...] = (64, 64)
    epochs: int = 4000
    learning_rate: float = 2e-3
    # Weight of the KL term against the per-grasp squared error summed over standardised motors
    # (beta = 1 is the plain ELBO of paper 000 Eq. 1).
    kl_weight: float = 1.0
    seed: int = 0
    # "cvae": condition into encoder and decoder; "vae": no condition; "ae": no condition, no
    # sampling and no KL term (the deterministic auto-encoder of paper 000's comparison).
    kind: str = "cvae"
    # How the CVAE's decoder takes the size label: "input" (one of the network's inputs, paper 000)
    # or "linear" (q = MLP(z, shape) + size * W shape: the label moves every posture of a shape
    # along one direction, so a lowered label is the same tightening everywhere; issue 11).
    size_label: str = "input"


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), nn.Tanh()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class CvaeNet(nn.Module):
    """Encoder [x, c] -> (mu, logvar); decoder [z, c] -> x. Tanh keeps the decoder smooth for
    the optimiser's Gauss-Newton steps (ReLU would give piecewise-constant Jacobians)."""

    def __init__(self, n_motors: int, condition_dim: int, config: CvaeConfig) -> None:
        super().__init__()
        self.latent_dim = config.latent_dim
        self.linear_label = config.size_label == "linear"
        self.encoder = _mlp(n_motors + condition_dim, config.hidden, 2 * config.latent_dim)
        self.decoder = _mlp(config.latent_dim + condition_dim - self.linear_label, config.hidden, n_motors)
        # per shape, the direction (standardised motors) a unit of size label moves the posture
        self.size_direction = nn.Linear(condition_dim - 1, n_motors, bias=False) if self.linear_label else None

    def decode(self, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        if self.size_direction is None:
            return self.decoder(torch.cat([z, c], dim=-1))
        shape = c[:, 1:]
        return self.decoder(torch.cat([z, shape], dim=-1)) + c[:, :1] * self.size_direction(shape)

    def forward(self, x: torch.Tensor, c: torch.Tensor, noise: torch.Tensor):
        stats = self.encoder(torch.cat([x, c], dim=-1))
        mu, logvar = stats[:, : self.latent_dim], stats[:, self.latent_dim :]
        z = mu + torch.exp(0.5 * logvar) * noise
        return self.decode(z, c), mu, logvar


def _to_mlp(seq: nn.Sequential) -> Mlp:
    linears = [m for m in seq if isinstance(m, nn.Linear)]
    return Mlp(
        tuple(m.weight.detach().numpy().copy() for m in linears),
        tuple(m.bias.detach().numpy().copy() for m in linears),
    )


def train_cvae(
    positions_deg: npt.ArrayLike,
    conditions: npt.ArrayLike,
    config: CvaeConfig,
) -> tuple[MlpSynergy, CvaeNet, dict]:
    """Full-batch Adam on MSE + KL. Returns the export, the torch net and the loss history."""
    if config.kind not in ("cvae", "vae", "ae"):
        raise ValueError(f"unknown kind {config.kind!r}")
    if config.size_label not in ("input", "linear") or (config.size_label == "linear" and config.kind != "cvae"):
        raise ValueError(f"size_label {config.size_label!r}: 'input', or 'linear' for a cvae")
    x_deg = np.asarray(positions_deg, dtype=np.float64)
    c = np.asarray(conditions, dtype=np.float64)
    conditional = config.kind == "cvae"
    if not conditional:
        c = np.zeros((x_deg.shape[0], 0))
    stochastic = config.kind != "ae"
    mean_deg = x_deg.mean(axis=0)
    std_deg = x_deg.std(axis=0)

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        generator = torch.Generator().manual_seed(config.seed)
        torch.manual_seed(config.seed)
        net = CvaeNet(x_deg.shape[1], c.shape[1], config).double()
        x = torch.from_numpy((x_deg - mean_deg) / std_deg)
        ct = torch.from_numpy(c)
        optimiser = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
        history = []
        for epoch in range(config.epochs):
            noise = torch.randn(x.shape[0], config.latent_dim, generator=generator, dtype=torch.float64)
            recon, mu, logvar = net(x, ct, noise if stochastic else torch.zeros_like(noise))
            reconstruction = ((recon - x) ** 2).sum(dim=1).mean()
            kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(dim=1)).mean()
            loss = reconstruction + (config.kl_weight * kl if stochastic else 0.0)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if epoch % 500 == 0 or epoch == config.epochs - 1:
                history.append(
                    {"epoch": epoch, "loss": loss.item(), "reconstruction": reconstruction.item(), "kl": kl.item()}
                )
    finally:
        torch.set_num_threads(previous_threads)

    info = {
        "kind": config.kind,
        "architecture": {
            "latent_dim": config.latent_dim,
            "condition_dim": int(np.asarray(conditions).shape[1]),
            "conditional": conditional,
            "hidden": list(config.hidden),
            "activation": "tanh",
            "n_motors": int(x_deg.shape[1]),
            "size_label": config.size_label,
        },
        "training": {**asdict(config), "hidden": list(config.hidden), "history": history},
    }
    exported = MlpSynergy(
        name=config.kind,
        encoder=_to_mlp(net.encoder),
        decoder=_to_mlp(net.decoder),
        mean_deg=mean_deg,
        std_deg=std_deg,
        latent_dim=config.latent_dim,
        condition_dim=int(np.asarray(conditions).shape[1]),
        info=info,
        conditional=conditional,
        size_direction=None if net.size_direction is None else net.size_direction.weight.detach().numpy().T.copy(),
    )
    return exported, net, info


def torch_decode(net: CvaeNet, exported: MlpSynergy, latent: npt.ArrayLike, condition: npt.ArrayLike) -> np.ndarray:
    """The torch decoder in degrees, for checking the export."""
    z = torch.from_numpy(np.atleast_2d(np.asarray(latent, dtype=np.float64)))
    c = torch.from_numpy(np.broadcast_to(np.asarray(condition, dtype=np.float64), (z.shape[0], exported.condition_dim)).copy())
    with torch.no_grad():
        x = (net.decode(z, c) if exported.conditional else net.decoder(z)).numpy()
    return x * exported.std_deg + exported.mean_deg
