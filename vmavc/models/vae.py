"""V: a convolutional VAE whose conv stack adapts to the frame size.

Frames are ``uint8 (B, H, W, 3)`` outside the model; inside, ``float (B, 3, H, W)`` in
[0, 1]. The encoder is a stack of stride-2 convolutions (kernel 4, padding 1), each halving
both sides (floor), as many as keep the smaller side at least 3 pixels (at most
``max_layers``); the decoder mirrors it with transposed convolutions whose output padding
restores the exact sizes, so any preset's frame size works and no size is hard-coded.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn

from vmavc.checkpoint import Loadable

COLOUR_LEVELS = 8  # colour quantisation of colour_weights: 8 levels per channel, 512 bins


def conv_plan(height: int, width: int, max_layers: int = 4, min_side: int = 3) -> list[tuple[int, int]]:
    """Feature-map sizes [(H, W) of the input, then after each stride-2 conv]."""
    sizes = [(height, width)]
    while len(sizes) <= max_layers:
        h, w = sizes[-1]
        nh, nw = h // 2, w // 2
        if min(nh, nw) < min_side:
            break
        sizes.append((nh, nw))
    if len(sizes) < 2:
        raise ValueError(f"frames of {height}x{width} are too small for the VAE (each side needs >= {2 * min_side})")
    return sizes


class VAE(Loadable, nn.Module):
    checkpoint_kind = "vae"

    """Convolutional VAE: frame (B, H, W, 3) uint8 <-> latent z (B, Z)."""

    def __init__(self, obs_shape: tuple[int, int, int], z_dim: int = 32, channels: tuple[int, ...] = (32, 64, 128, 256)):
        super().__init__()
        h, w, c = obs_shape
        self.config = {"obs_shape": tuple(obs_shape), "z_dim": z_dim, "channels": tuple(channels)}
        self.obs_shape, self.z_dim = tuple(obs_shape), z_dim
        self.sizes = conv_plan(h, w, max_layers=len(channels))
        chans = [c, *channels[: len(self.sizes) - 1]]
        self.encoder = nn.Sequential(
            *[m for i in range(len(chans) - 1) for m in (nn.Conv2d(chans[i], chans[i + 1], 4, 2, 1), nn.ReLU(inplace=True))]
        )
        fh, fw = self.sizes[-1]
        self.flat = chans[-1] * fh * fw
        self.fc_mu = nn.Linear(self.flat, z_dim)
        self.fc_logstd = nn.Linear(self.flat, z_dim)
        self.fc_dec = nn.Linear(z_dim, self.flat)
        layers: list[nn.Module] = []
        for i in range(len(chans) - 1, 0, -1):
            (ih, iw), (oh, ow) = self.sizes[i], self.sizes[i - 1]
            pad = (oh - 2 * ih, ow - 2 * iw)  # 0 or 1: undo the floor of the encoder's halving
            layers.append(nn.ConvTranspose2d(chans[i], chans[i - 1] if i > 1 else c, 4, 2, 1, output_padding=pad))
            if i > 1:
                layers.append(nn.ReLU(inplace=True))  # in place: no second copy of each feature map
        self.decoder = nn.Sequential(*layers)

    # ------------------------------------------------------------------ interface
    @staticmethod
    def to_input(frames: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [0, 1]."""
        return frames.permute(0, 3, 1, 2).float().div_(255.0)

    def _encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feat = self.encoder(x).flatten(1)  # float32 out even under bf16 autocast (.float() is free otherwise)
        return self.fc_mu(feat).float(), self.fc_logstd(feat).float().clamp(-10.0, 4.0)

    def _decode(self, z: torch.Tensor) -> torch.Tensor:
        fh, fw = self.sizes[-1]
        x = self.decoder[:-1](self.fc_dec(z).relu().view(len(z), -1, fh, fw))
        # the last layer draws the pixels: in float32 even under bf16 autocast (bfloat16's 8-bit
        # mantissa blurs the logits of a 0.0002-per-pixel reconstruction; the layer is cheap)
        with torch.autocast(x.device.type, enabled=False):
            return torch.sigmoid(self.decoder[-1](x.float()))  # (B, 3, H, W)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x float (B, 3, H, W) -> (reconstruction (B, 3, H, W), mu (B, Z), logstd (B, Z))."""
        mu, logstd = self._encode(x)
        z = mu + torch.randn_like(mu) * logstd.exp()
        return self._decode(z), mu, logstd

    @torch.no_grad()
    def encode(self, frames: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 frames (B, H, W, 3) -> latent mean and log-std, each (B, Z)."""
        if isinstance(frames, np.ndarray) and not frames.flags.writeable:
            # gymnasium's frames are often read-only; torch warns on those (it would share their
            # memory): copy that one, in the same layout (a writable array is still shared, no copy)
            frames = frames.copy(order="K")
        frames = torch.as_tensor(frames)
        if frames.shape[1:] != self.obs_shape:
            raise ValueError(f"this VAE takes frames of shape {self.obs_shape}, got {tuple(frames.shape[1:])}")
        dev = next(self.parameters()).device
        return self._encode(self.to_input(frames.to(dev)))

    @torch.no_grad()
    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """latent z (B, Z) -> float frames in [0, 1], (B, H, W, 3)."""
        return self._decode(z).permute(0, 2, 3, 1)



def colour_bins(frames: torch.Tensor | np.ndarray, levels: int = COLOUR_LEVELS) -> torch.Tensor:
    """uint8 frames (..., 3) -> each pixel's colour bin (...,) in [0, levels**3), int32: every
    channel quantised to ``levels`` equal steps. Quantised in uint8 (a shift where the step is a
    power of two): int64 floor division cost about 13% of V's training step on the CPU."""
    f = torch.as_tensor(frames)
    if f.dtype != torch.uint8:
        raise ValueError(f"colour_bins takes uint8 frames, got {f.dtype}")
    step = 256 // levels
    q = (torch.bitwise_right_shift(f, step.bit_length() - 1) if step & (step - 1) == 0 else f // step).int()
    return (q[..., 0] * levels + q[..., 1]) * levels + q[..., 2]


def colour_weights(frames: np.ndarray, power: float, max_weight: float = 100.0, levels: int = COLOUR_LEVELS) -> torch.Tensor:
    """Per-colour-bin reconstruction weights ``freq ** -power``, from the colour frequencies of
    ``frames`` (uint8 (N, H, W, 3)), normalised so that the mean weight over their pixels is 1
    and capped at ``max_weight``; bins absent from ``frames`` get weight 1.

    A plain pixel sum lets a VAE ignore small objects: in the penetration mission the aircraft
    covers 10-26 of 4,096 pixels and the target about 32, and the unweighted VAE reconstructs
    neither (it learns the large circles and the background). Weighting each pixel's squared
    error by how rare its true colour is (``power`` 0.5 gives the aircraft's white about 14 times
    the background's weight) makes them worth learning. ``power = 0`` gives all-ones weights,
    i.e. the paper's loss.
    """
    counts = torch.bincount(colour_bins(frames).flatten().long(), minlength=levels**3).double()
    freq = counts / counts.sum()
    w = torch.ones_like(freq)
    present = counts > 0
    w[present] = freq[present] ** -power
    w[present] /= (freq[present] * w[present]).sum()
    return w.clamp(max=max_weight).float()


def vae_loss(
    recon: torch.Tensor, target: torch.Tensor, mu: torch.Tensor, logstd: torch.Tensor, kl_tolerance: float = 0.0,
    pixel_weight: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """The paper's VAE loss, per sample, averaged over the batch.

    recon, target: (B, C, H, W) in [0, 1]; mu, logstd: (B, Z); pixel_weight: optional (B, H, W)
    weight of each pixel's squared error (summed over channels), e.g. from :func:`colour_weights`.
    ``recon_loss = sum_pixels w * (recon - target)^2`` (w = 1 without ``pixel_weight``);
    ``kl = 1/2 * sum_m (mu_m^2 + sigma_m^2 - ln sigma_m^2 - 1)``, floored at
    ``kl_tolerance * Z`` nats ("free bits", as in World Models) when ``kl_tolerance > 0``.
    Returns {"loss", "recon", "kl"} (kl before the floor).
    """
    se = (recon - target).pow(2)
    if pixel_weight is not None:
        se = se * pixel_weight.unsqueeze(1)
    recon_l = se.flatten(1).sum(1).mean()
    kl = 0.5 * (mu.pow(2) + (2 * logstd).exp() - 2 * logstd - 1).sum(1).mean()
    kl_term = torch.clamp(kl, min=kl_tolerance * mu.shape[1]) if kl_tolerance > 0 else kl
    return {"loss": recon_l + kl_term, "recon": recon_l, "kl": kl}

