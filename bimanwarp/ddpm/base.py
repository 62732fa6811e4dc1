"""What every grasp generator shares: the object encoder and the per-dimension normalization of grasp vectors."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .pointnet import PointNet


class GraspModel(nn.Module):
    """PointNet feature of the object + grasp vectors normalized by dataset statistics.

    Subclasses (``kind``) add ``loss(x0, points, obj=None)`` and ``sample(points, n, ...)``
    in physical units, which training, sampling and evaluation call alike."""

    kind = "?"

    def __init__(self, x_dim: int, feature_dim: int, point_widths: tuple[int, ...]):
        super().__init__()
        self.x_dim = x_dim
        self.encoder = PointNet(feature_dim, point_widths)
        self.register_buffer("mean", torch.zeros(x_dim))
        self.register_buffer("std", torch.ones(x_dim))

    def set_normalization(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.std.copy_(torch.as_tensor(np.maximum(std, 1e-4), dtype=torch.float32))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std + self.mean

    def features(self, points: torch.Tensor, obj: torch.Tensor | None = None) -> torch.Tensor:
        """(B, F) object features: ``points`` (B, N, 3), one cloud per grasp; or (K, N, 3) with
        ``obj`` (B,) the cloud of each grasp, each cloud encoded once (the encoder normalizes
        per cloud, so losses and gradients are those of one cloud per grasp)."""
        f = self.encoder(points)
        return f if obj is None else f[obj]
