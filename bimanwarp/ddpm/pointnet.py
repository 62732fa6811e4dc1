"""PointNet encoder: (B, N, 3) object surface points -> (B, 1024) feature."""

from __future__ import annotations

import torch
from torch import nn

#: object points are divided by this many metres (fixed, so the model still sees absolute size)
POINT_SCALE = 0.2


class PointNet(nn.Module):
    """Shared per-point MLP (3 -> 64 -> 128 -> 1024, BatchNorm-free) and a max pool."""

    def __init__(self, feature_dim: int = 1024, widths: tuple[int, ...] = (64, 128)):
        super().__init__()
        dims = (3,) + tuple(widths) + (feature_dim,)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            layers.append(nn.Conv1d(a, b, 1))
            if i < len(dims) - 2:
                layers += [nn.GroupNorm(8 if b % 8 == 0 else 1, b), nn.ReLU()]
        self.mlp = nn.Sequential(*layers)
        self.feature_dim = feature_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        x = self.mlp((points / POINT_SCALE).transpose(1, 2))  # (B, F, N)
        return x.max(dim=2).values
