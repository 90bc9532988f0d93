"""Temporal 1D convolutional U-Net with FiLM conditioning (diffusion step + observations).

Input and output are sequences (B, T, C) over the horizon T; internally (B, C, T). The
conditioning vector = [sinusoidal embedding of the diffusion step -> MLP, optional global
condition (optionally through an MLP encoder)] modulates every residual block with a
per-channel scale and bias (FiLM).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from policy.diffusion.config import UNetConfig


class SinusoidalStepEmbedding(nn.Module):
    """Diffusion step t (B,) -> (B, dim) sin/cos features at geometric frequencies."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


def activation(name: str) -> nn.Module:
    """``"mish"`` (Diffusion Policy's choice) or ``"silu"`` (about 3x cheaper on CPU)."""
    if name == "mish":
        return nn.Mish()
    if name == "silu":
        return nn.SiLU()
    raise ValueError(f"activation {name!r}: expected 'mish' or 'silu'")


class ConvNormAct(nn.Sequential):
    """Conv1d -> GroupNorm -> activation (length preserving)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int, act: str = "silu") -> None:
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
            nn.GroupNorm(min(groups, c_out), c_out),
            activation(act),
        )


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts the first block's output per channel."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, act: str = "silu") -> None:
        super().__init__()
        self.block1 = ConvNormAct(c_in, c_out, kernel, groups, act)
        self.block2 = ConvNormAct(c_out, c_out, kernel, groups, act)
        self.film = nn.Sequential(activation(act), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.block1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = h * (1.0 + scale) + bias
        return self.block2(h) + self.skip(x)


class ConditionalUNet1D(nn.Module):
    """(B, T, in_dim) noisy sequence, step (B,), global cond (B, G) -> (B, T, out_dim).

    Encoder level i (channels ``down_dims[i]``, horizon T / 2^i): two FiLM residual blocks,
    then a stride-2 conv (not after the last level). Two middle blocks. Decoder level i
    (from the coarsest up): transposed-conv upsampling, concatenation with the encoder
    output of the SAME resolution, two FiLM residual blocks. Every resolution keeps its skip
    connection, so per-step detail (independent noise on each of the 30 state entries)
    reaches the output without passing a downsampling bottleneck.
    ``T`` must be divisible by ``2 ** (len(down_dims) - 1)``.
    """

    def __init__(self, in_dim: int, out_dim: int, global_cond_dim: int, cfg: UNetConfig) -> None:
        super().__init__()
        dims = list(cfg.down_dims)
        k, g, e, a = cfg.kernel_size, cfg.n_groups, cfg.step_embed_dim, cfg.activation
        self.step_embed = nn.Sequential(
            SinusoidalStepEmbedding(e), nn.Linear(e, 4 * e), activation(a), nn.Linear(4 * e, e)
        )
        self.global_cond_dim = global_cond_dim
        self.cond_encoder = None
        enc = tuple(cfg.cond_encoder_dims) if global_cond_dim else ()
        if enc:
            layers: list[nn.Module] = []
            c_prev = global_cond_dim
            for i, c in enumerate(enc):
                layers.append(nn.Linear(c_prev, c))
                if i < len(enc) - 1:  # the last layer stays linear: every FiLM layer starts with the activation
                    layers.append(activation(a))
                c_prev = c
            self.cond_encoder = nn.Sequential(*layers)
        cond_dim = e + (enc[-1] if enc else global_cond_dim)
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        c_prev = in_dim
        for i, c in enumerate(dims):
            self.down.append(
                nn.ModuleList([FiLMResidualBlock(c_prev, c, cond_dim, k, g, a), FiLMResidualBlock(c, c, cond_dim, k, g, a)])
            )
            if i < len(dims) - 1:
                self.downsample.append(nn.Conv1d(c, c, 3, stride=2, padding=1))
            c_prev = c
        self.mid = nn.ModuleList(
            [FiLMResidualBlock(dims[-1], dims[-1], cond_dim, k, g, a), FiLMResidualBlock(dims[-1], dims[-1], cond_dim, k, g, a)]
        )
        self.upsample = nn.ModuleList()
        self.up = nn.ModuleList()
        for i in reversed(range(len(dims) - 1)):
            c_lo, c_hi = dims[i], dims[i + 1]
            self.upsample.append(nn.ConvTranspose1d(c_hi, c_hi, 4, stride=2, padding=1))
            self.up.append(
                nn.ModuleList(
                    [FiLMResidualBlock(c_hi + c_lo, c_lo, cond_dim, k, g, a), FiLMResidualBlock(c_lo, c_lo, cond_dim, k, g, a)]
                )
            )
        self.final = nn.Sequential(ConvNormAct(dims[0], dims[0], k, g, a), nn.Conv1d(dims[0], out_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, global_cond: torch.Tensor | None = None) -> torch.Tensor:
        cond = self.step_embed(t)
        if self.global_cond_dim:
            if global_cond is None:
                raise ValueError("ConditionalUNet1D: this network needs a global condition")
            if self.cond_encoder is not None:
                global_cond = self.cond_encoder(global_cond)
            cond = torch.cat([cond, global_cond], dim=-1)
        h = x.transpose(1, 2)
        skips = []
        for i, (res1, res2) in enumerate(self.down):
            h = res2(res1(h, cond), cond)
            if i < len(self.downsample):
                skips.append(h)
                h = self.downsample[i](h)
        for res in self.mid:
            h = res(h, cond)
        for up, (res1, res2) in zip(self.upsample, self.up):
            h = torch.cat([up(h), skips.pop()], dim=1)
            h = res2(res1(h, cond), cond)
        return self.final(h).transpose(1, 2)
