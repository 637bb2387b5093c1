"""The paper's shape VAE (Sect. 2.2, Tables 1-2) in PyTorch, with a width multiplier.

Encoder (Table 1), input (B, 1, 64, 64) grey levels in [0, 1]:
  Conv2d k4 s2 p2 + ReLU to 64, 128, 256, 512, 1024 channels (64 -> 33 -> 17 -> 9 -> 5 -> 3 px),
  global average pool (1024,), Linear 1024 -> 2048 (no activation), then two Linear 2048 -> d heads
  for mu and log sigma.
Decoder (Table 2), input z (B, d):
  Linear d -> 1024 (no activation), view (1024, 1, 1), ConvTranspose2d k3 s2 (no padding) + ReLU to
  512, 256, 128, 64 channels (1 -> 3 -> 7 -> 15 -> 31 px), ConvTranspose2d k4 s2 to 1 channel
  (31 -> 64 px), sigmoid.

``width`` multiplies every channel count and hidden size (1.0 = the paper's 19.6 M parameters,
0.5 = 4.9 M, 0.25 = 1.2 M); ``latent_dim`` is d (the paper's 20). The decoder returns logits and
the sigmoid is applied by :meth:`Decoder.probs` (or inside the loss, as binary cross-entropy with
logits), which is the same function as Table 2's sigmoid layer but numerically safer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional

from warpgrain.errors import UserError
from warpgrain.shape.raster import IMAGE_SIZE  # the network's input and output: the raster's images
from warpgrain.vae.subspace import LATENT_DIM

ENCODER_CHANNELS = (64, 128, 256, 512, 1024)
"""Table 1: channels of the five convolutions at width 1."""
ENCODER_HIDDEN = 2048
"""Table 1: size of the linear layer after the pool at width 1."""
DECODER_CHANNELS = (1024, 512, 256, 128, 64)
"""Table 2: size of the first linear layer, then channels of the k3 transposed convolutions."""


@dataclass(frozen=True)
class VAEConfig:
    """Architecture hyper-parameters (stored with the weights)."""

    latent_dim: int = LATENT_DIM
    """d, the latent size."""
    width: float = 1.0
    """Multiplier on every channel count and hidden size; 1.0 is the paper's network."""

    def __post_init__(self) -> None:
        if not (isinstance(self.latent_dim, int) and self.latent_dim >= 1):
            raise UserError(f"latent_dim must be a positive integer, got {self.latent_dim!r}")
        if not (self.width > 0 and round(64 * self.width) >= 1):
            raise UserError(f"width must be a positive multiplier (e.g. 1, 0.5, 0.25), got {self.width!r}")

    def scaled(self, n: int) -> int:
        """Channel count ``n`` at this width (at least 1)."""
        return max(1, int(round(n * self.width)))

    def to_dict(self) -> dict:
        """JSON-able form."""
        return asdict(self)


class Encoder(nn.Module):
    """Table 1: image (B, 1, 64, 64) -> (mu (B, d), log_sigma (B, d))."""

    def __init__(self, config: VAEConfig) -> None:
        super().__init__()
        chans = [1] + [config.scaled(c) for c in ENCODER_CHANNELS]
        layers: list[nn.Module] = []
        for cin, cout in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(cin, cout, kernel_size=4, stride=2, padding=2), nn.ReLU()]
        self.features = nn.Sequential(*layers)
        """Layers 1-6 of Table 1: (B, 1, 64, 64) -> (B, 1024 w, 3, 3)."""
        self.pool = nn.AdaptiveAvgPool2d(1)
        """Layer 7: global average pool -> (B, 1024 w, 1, 1)."""
        hidden = config.scaled(ENCODER_HIDDEN)
        self.hidden = nn.Linear(chans[-1], hidden)
        """Layer 8: (B, 1024 w) -> (B, 2048 w), no activation (as the table)."""
        self.mu = nn.Linear(hidden, config.latent_dim)
        """Layer 9, mean head: (B, 2048 w) -> (B, d)."""
        self.log_sigma = nn.Linear(hidden, config.latent_dim)
        """Layer 9, spread head: (B, 2048 w) -> (B, d), log of the posterior std."""

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.pool(self.features(x)).flatten(1)
        h = self.hidden(h)
        return self.mu(h), self.log_sigma(h)


class Decoder(nn.Module):
    """Table 2: z (B, d) -> logits (B, 1, 64, 64); :meth:`probs` applies the final sigmoid."""

    def __init__(self, config: VAEConfig) -> None:
        super().__init__()
        chans = [config.scaled(c) for c in DECODER_CHANNELS]
        self.linear = nn.Linear(config.latent_dim, chans[0])
        """Layer 1: (B, d) -> (B, 1024 w), no activation (as the table)."""
        layers: list[nn.Module] = []
        for cin, cout in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.ConvTranspose2d(cin, cout, kernel_size=3, stride=2), nn.ReLU()]
        layers.append(nn.ConvTranspose2d(chans[-1], 1, kernel_size=4, stride=2))
        self.deconv = nn.Sequential(*layers)
        """Layers 2-6: (B, 1024 w, 1, 1) -> (B, 1, 64, 64) logits."""

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.linear(z)
        return self.deconv(h.view(h.shape[0], -1, 1, 1))

    def probs(self, z: torch.Tensor) -> torch.Tensor:
        """Decoded image (B, 1, 64, 64), grey levels in (0, 1) (Table 2's sigmoid output)."""
        return torch.sigmoid(self.forward(z))


class ShapeVAEModel(nn.Module):
    """Encoder + decoder + the reparameterisation ``z = mu + sigma * eps``."""

    def __init__(self, config: VAEConfig | None = None) -> None:
        super().__init__()
        self.config = config or VAEConfig()
        self.encoder = Encoder(self.config)
        self.decoder = Decoder(self.config)

    def forward(
        self, x: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x (B, 1, 64, 64) -> (logits (B, 1, 64, 64), mu (B, d), log_sigma (B, d)).

        In training mode z is sampled (with ``generator`` when given, for reproducibility); in
        eval mode z = mu.
        """
        mu, log_sigma = self.encoder(x)
        if self.training:
            eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
            z = mu + torch.exp(log_sigma) * eps
        else:
            z = mu
        return self.decoder(z), mu, log_sigma


def vae_loss(
    logits: torch.Tensor, target: torch.Tensor, mu: torch.Tensor, log_sigma: torch.Tensor, beta: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Paper eq. 5 per image, averaged over the batch: (total, reconstruction, KL), scalars.

    Reconstruction: binary cross-entropy summed over the 64 x 64 pixels (-log p(x|z) of a Bernoulli
    decoder); KL(N(mu, sigma^2) || N(0, 1)) summed over the d latent dimensions; total =
    reconstruction + ``beta`` * KL (beta = 1 is the paper's loss).
    """
    b = target.shape[0]
    recon = functional.binary_cross_entropy_with_logits(logits, target, reduction="sum") / b
    kl = 0.5 * torch.sum(mu**2 + torch.exp(2.0 * log_sigma) - 1.0 - 2.0 * log_sigma) / b
    return recon + beta * kl, recon, kl


def n_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def layer_output_shapes(model: ShapeVAEModel, batch: int = 2) -> dict[str, list[tuple[int, ...]]]:
    """Output shape (without the batch axis) of every layer of the encoder and the decoder.

    Returns ``{"encoder": [...], "decoder": [...]}`` in Table 1/2 order: the encoder list has each
    conv (after its ReLU), the pool, the hidden linear, then mu and log-sigma; the decoder list has
    the linear, each transposed conv (after its ReLU) and the sigmoid output.
    """
    was_training = model.training
    model.eval()
    shapes: dict[str, list[tuple[int, ...]]] = {"encoder": [], "decoder": []}
    with torch.no_grad():
        x = torch.zeros(batch, 1, IMAGE_SIZE, IMAGE_SIZE)
        enc = model.encoder
        for layer in enc.features:
            x = layer(x)
            if isinstance(layer, nn.ReLU):
                shapes["encoder"].append(tuple(x.shape[1:]))
        x = enc.pool(x)
        shapes["encoder"].append(tuple(x.shape[1:]))
        x = enc.hidden(x.flatten(1))
        shapes["encoder"].append(tuple(x.shape[1:]))
        shapes["encoder"].append(tuple(enc.mu(x).shape[1:]))
        shapes["encoder"].append(tuple(enc.log_sigma(x).shape[1:]))
        dec = model.decoder
        z = torch.zeros(batch, model.config.latent_dim)
        h = dec.linear(z)
        shapes["decoder"].append(tuple(h.shape[1:]))
        h = h.view(batch, -1, 1, 1)
        layers = list(dec.deconv)
        for layer in layers:
            h = layer(h)
            if isinstance(layer, nn.ReLU):
                shapes["decoder"].append(tuple(h.shape[1:]))
        shapes["decoder"].append(tuple(torch.sigmoid(h).shape[1:]))
    model.train(was_training)
    return shapes
