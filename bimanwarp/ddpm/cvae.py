"""The CVAE baseline of the paper's Sec. IV-B (after Jiang et al. 2021, GraspTTA's generator):
a conditional variational autoencoder over the same normalized 62-D grasp vectors, conditioned on
the same PointNet object feature. One decoder pass per grasp instead of a T-step chain.

Encoder q(z | x, O): the grasp and the object feature -> the mean and log-variance of a
``latent_dim``-D Gaussian; decoder p(x | z, O): a latent and the feature -> the grasp. Trained on
the negative ELBO under a unit-variance Gaussian decoder in normalized units, per grasp dimension:
(1/2 ||x_hat - x||^2 + kl_weight * KL(q || N(0, I))) / x_dim. Sampling draws z ~ N(0, I).
"""

from __future__ import annotations

import torch
from torch import nn

from ..errors import BimanwarpError
from .base import GraspModel
from .denoiser import ResBlock

COND_DIM = 256  #: the object feature is projected to this many numbers that FiLM-condition every block


class _MLP(nn.Module):
    """Linear in, residual blocks FiLM-conditioned on the object, linear out."""

    def __init__(self, dim_in: int, dim_out: int, widths: tuple[int, ...]):
        super().__init__()
        self.inp = nn.Linear(dim_in, widths[0])
        self.blocks = nn.ModuleList(ResBlock(a, b, COND_DIM) for a, b in zip(widths, widths[1:] + widths[-1:]))
        self.out = nn.Sequential(nn.LayerNorm(widths[-1]), nn.SiLU(), nn.Linear(widths[-1], dim_out))

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for blk in self.blocks:
            h = blk(h, cond)
        return self.out(h)


class GraspCVAE(GraspModel):
    kind = "cvae"

    def __init__(self, x_dim: int = 62, feature_dim: int = 1024, widths: tuple[int, ...] = (512, 256, 128),
                 point_widths: tuple[int, ...] = (64, 128), latent_dim: int = 64, kl_weight: float = 1.0):
        super().__init__(x_dim, feature_dim, point_widths)
        if latent_dim < 1 or not kl_weight >= 0:
            raise BimanwarpError(f"CVAE needs latent_dim >= 1 and kl_weight >= 0, got {latent_dim} and {kl_weight}")
        self.latent_dim, self.kl_weight = int(latent_dim), float(kl_weight)
        self.cond = nn.Sequential(nn.Linear(feature_dim, COND_DIM), nn.SiLU(), nn.Linear(COND_DIM, COND_DIM))
        self.enc = _MLP(x_dim, 2 * latent_dim, tuple(widths))
        self.dec = _MLP(latent_dim, x_dim, tuple(widths[::-1]))

    def encode(self, z0: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.enc(z0, cond).chunk(2, dim=1)
        return mu, logvar.clamp(-20.0, 10.0)

    def loss(self, x0: torch.Tensor, points: torch.Tensor, obj: torch.Tensor | None = None) -> torch.Tensor:
        """Negative ELBO per grasp dimension (module doc); ``points``/``obj`` as :meth:`GraspModel.features`."""
        cond = self.cond(self.features(points, obj))
        z0 = self.normalize(x0)
        mu, logvar = self.encode(z0, cond)
        lat = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
        rec = 0.5 * ((self.dec(lat, cond) - z0) ** 2).sum(dim=1)
        kl = 0.5 * (mu**2 + logvar.exp() - 1.0 - logvar).sum(dim=1)
        return ((rec + self.kl_weight * kl) / self.x_dim).mean()

    def _condition(self, points: torch.Tensor, n: int) -> torch.Tensor:
        """The FiLM condition of one object's cloud ((1, N, 3) or (N, 3)) for ``n`` grasps."""
        if points.dim() == 2:
            points = points[None]
        return self.cond(self.encoder(points)).expand(n, -1)

    @torch.no_grad()
    def sample(self, points: torch.Tensor, n: int, sampler: str = "cvae", steps: int | None = None, generator: torch.Generator | None = None,
               guide=None) -> torch.Tensor:
        """n grasp vectors for one object (points (1, N, 3) or (N, 3)): z ~ N(0, I), decoded.
        ``sampler`` and ``steps`` are the diffusion models' and ignored; a ``guide`` is refused."""
        if guide is not None:
            raise BimanwarpError("energy guidance (--guide) steers a diffusion chain; a CVAE decodes in one pass")
        cond = self._condition(points, n)
        lat = torch.randn(n, self.latent_dim, device=points.device, generator=generator)
        return self.denormalize(self.dec(lat, cond))

    @torch.no_grad()
    def reconstruct(self, x0: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Grasps (B, x_dim) through the encoder's mean and the decoder: how well the model has learned them."""
        cond = self._condition(points, len(x0))
        mu, _ = self.encode(self.normalize(x0), cond)
        return self.denormalize(self.dec(mu, cond))
