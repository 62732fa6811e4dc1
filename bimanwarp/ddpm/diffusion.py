"""DDPM (Ho et al. 2020): linear beta schedule, the eps-loss (paper eq. 6), DDPM and DDIM samplers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import BimanwarpError
from .base import GraspModel
from .denoiser import Denoiser


@dataclass(frozen=True)
class Schedule:
    """beta_t linear from beta_start to beta_end over T steps; alpha_bar_t = prod_{s<=t} (1 - beta_s)."""

    T: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02

    def betas(self) -> np.ndarray:
        return np.linspace(self.beta_start, self.beta_end, self.T, dtype=np.float64)

    def alpha_bar(self) -> np.ndarray:
        return np.cumprod(1.0 - self.betas())


class GraspDiffusion(GraspModel):
    """PointNet feature of the object + a denoiser over normalized grasp vectors."""

    kind = "ddpm"

    def __init__(self, x_dim: int = 62, schedule: Schedule = Schedule(), feature_dim: int = 1024,
                 widths: tuple[int, ...] = (512, 256, 128), point_widths: tuple[int, ...] = (64, 128)):
        super().__init__(x_dim, feature_dim, point_widths)
        self.schedule = schedule
        self.denoiser = Denoiser(x_dim, feature_dim, widths)
        betas = torch.tensor(schedule.betas(), dtype=torch.float32)
        ab = torch.tensor(schedule.alpha_bar(), dtype=torch.float32)
        self.register_buffer("betas", betas)
        self.register_buffer("alpha_bar", ab)

    # -- training
    def loss(self, x0: torch.Tensor, points: torch.Tensor, obj: torch.Tensor | None = None) -> torch.Tensor:
        """E_{t, eps} || eps - eps_theta(sqrt(ab_t) x0 + sqrt(1 - ab_t) eps, t, f(O)) ||^2 (eq. 6).

        ``points`` is (B, N, 3), one cloud per grasp; or, with ``obj`` (B,) given, (K, N, 3), one cloud per
        object and ``obj`` the cloud of each grasp: each cloud is then encoded once, not once per grasp
        (the encoder normalizes per cloud, so the loss and its gradient are the same)."""
        feature = self.features(points, obj)
        z0 = self.normalize(x0)
        B = z0.shape[0]
        t = torch.randint(0, self.schedule.T, (B,), device=z0.device)
        eps = torch.randn_like(z0)
        ab = self.alpha_bar[t][:, None]
        zt = ab.sqrt() * z0 + (1 - ab).sqrt() * eps
        return ((eps - self.denoiser(zt, t, feature)) ** 2).mean()

    # -- sampling
    @torch.no_grad()
    def sample(self, points: torch.Tensor, n: int, sampler: str = "ddpm", steps: int | None = None, generator: torch.Generator | None = None,
               guide=None) -> torch.Tensor:
        """n grasp vectors for one object (points (1, N, 3) or (N, 3)). ``sampler``: "ddpm" runs the
        full T-step ancestral chain; "ddim" the deterministic DDIM (eta = 0) on ``steps`` timesteps.

        ``guide``: an object with ``applies(t, t_next) -> bool`` (whether the step from t to t_next
        is guided) and ``__call__(t, x0) -> x0'`` (grasps in
        physical units, (n, x_dim)): at the steps it applies to, the model's estimate of the clean
        grasp is replaced by the guide's (e.g. a few energy steps on it) and the step continues
        with the noise prediction consistent with that estimate."""
        if points.dim() == 2:
            points = points[None]
        dev = points.device
        feat = self.encoder(points).expand(n, -1)
        z = torch.randn(n, self.x_dim, device=dev, generator=generator)
        T = self.schedule.T
        if sampler == "ddpm":
            z = self._ancestral(z, feat, T - 1, generator, guide)
        elif sampler == "ddim":
            steps = 50 if steps is None else steps
            if not 1 <= steps <= T:
                raise BimanwarpError(f"DDIM needs 1 to T = {T} steps, got {steps}")
            ts = np.linspace(T - 1, 0, steps).round().astype(int)
            for i, t in enumerate(ts):
                tt = torch.full((n,), int(t), device=dev, dtype=torch.long)
                eps = self.denoiser(z, tt, feat)
                ab = self.alpha_bar[t]
                z0 = (z - (1 - ab).sqrt() * eps) / ab.sqrt()
                t_next = int(ts[i + 1]) if i + 1 < len(ts) else -1  # -1: the last step lands on the clean grasp
                if guide is not None and guide.applies(int(t), t_next):
                    z0, eps = self._guided(guide, int(t), z, z0)
                ab_prev = self.alpha_bar[t_next] if t_next >= 0 else torch.tensor(1.0, device=dev)
                z = ab_prev.sqrt() * z0 + (1 - ab_prev).sqrt() * eps
        else:
            raise ValueError(f"unknown sampler {sampler!r} (ddpm or ddim)")
        return self.denormalize(z)

    def _guided(self, guide, t: int, z: torch.Tensor, z0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The guide's clean-grasp estimate (normalized) and the noise prediction consistent with it."""
        ab = self.alpha_bar[t]
        z0 = self.normalize(guide(t, self.denormalize(z0)).to(z.dtype))
        return z0, (z - ab.sqrt() * z0) / (1 - ab).sqrt()

    def _ancestral(self, z: torch.Tensor, feat: torch.Tensor, t_start: int, generator: torch.Generator | None, guide=None) -> torch.Tensor:
        """The DDPM reverse chain from step ``t_start`` down to 0 (normalized units)."""
        n, dev = z.shape[0], z.device
        for t in range(t_start, -1, -1):
            tt = torch.full((n,), t, device=dev, dtype=torch.long)
            eps = self.denoiser(z, tt, feat)
            beta, ab = self.betas[t], self.alpha_bar[t]
            if guide is not None and guide.applies(t, t - 1):
                _, eps = self._guided(guide, t, z, (z - (1 - ab).sqrt() * eps) / ab.sqrt())
            mean = (z - beta / (1 - ab).sqrt() * eps) / (1 - beta).sqrt()
            if t > 0:
                var = beta * (1 - self.alpha_bar[t - 1]) / (1 - ab)  # posterior variance
                z = mean + var.sqrt() * torch.randn(z.shape, device=dev, generator=generator)
            else:
                z = mean
        return z

    @torch.no_grad()
    def denoise_from(self, x0: torch.Tensor, points: torch.Tensor, t0: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Noise grasps ``x0`` (B, x_dim, physical units) to step ``t0`` (q(x_t0 | x0)) and run the DDPM
        chain back to 0 -- a test of how precisely the model has learned the data near them."""
        if not 0 <= t0 < self.schedule.T:
            raise ValueError(f"t0 must be in [0, {self.schedule.T}), got {t0}")
        if points.dim() == 2:
            points = points[None]
        z0 = self.normalize(x0)
        ab = self.alpha_bar[t0]
        z = ab.sqrt() * z0 + (1 - ab).sqrt() * torch.randn(z0.shape, device=z0.device, generator=generator)
        return self.denormalize(self._ancestral(z, self.encoder(points).expand(len(x0), -1), t0, generator))
