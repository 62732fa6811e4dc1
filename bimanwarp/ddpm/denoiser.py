"""Noise predictor: a U-Net-style residual MLP with sinusoidal time embedding and object feature."""

from __future__ import annotations

import math

import torch
from torch import nn


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of integer timesteps (B,) -> (B, dim) (Vaswani et al.)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=1)


class ResBlock(nn.Module):
    def __init__(self, dim_in: int, dim_out: int, cond_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim_in)
        self.fc1 = nn.Linear(dim_in, dim_out)
        self.film = nn.Linear(cond_dim, 2 * dim_out)  # scale and shift from (time, object)
        self.fc2 = nn.Linear(dim_out, dim_out)
        self.skip = nn.Identity() if dim_in == dim_out else nn.Linear(dim_in, dim_out)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.fc1(self.act(self.norm(x)))
        scale, shift = self.film(cond).chunk(2, dim=1)
        h = h * (1 + scale) + shift
        h = self.fc2(self.act(h))
        return self.skip(x) + h


class Denoiser(nn.Module):
    """eps_theta(x_t, t, feature): down blocks, a middle block, up blocks fed the down skips."""

    def __init__(self, x_dim: int = 62, feature_dim: int = 1024, widths: tuple[int, ...] = (512, 256, 128), time_dim: int = 128):
        super().__init__()
        cond_dim = 256
        self.time_dim = time_dim
        self.cond = nn.Sequential(nn.Linear(time_dim + feature_dim, cond_dim), nn.SiLU(), nn.Linear(cond_dim, cond_dim))
        self.inp = nn.Linear(x_dim, widths[0])
        self.down = nn.ModuleList(ResBlock(a, b, cond_dim) for a, b in zip(widths[:-1], widths[1:]))
        self.mid = ResBlock(widths[-1], widths[-1], cond_dim)
        rev = widths[::-1]
        self.up = nn.ModuleList(ResBlock(a + b, b, cond_dim) for a, b in zip(rev[:-1], rev[1:]))  # input: h and the skip
        self.out = nn.Sequential(nn.LayerNorm(widths[0]), nn.SiLU(), nn.Linear(widths[0], x_dim))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        c = self.cond(torch.cat([timestep_embedding(t, self.time_dim), feature], dim=1))
        h = self.inp(x)
        skips = []
        for blk in self.down:
            skips.append(h)
            h = blk(h, c)
        h = self.mid(h, c)
        for blk in self.up:
            h = blk(torch.cat([h, skips.pop()], dim=1), c)
        return self.out(h)
