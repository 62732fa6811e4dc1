"""Device selection: every public function takes ``device=`` ("cpu", "cuda", "cuda:1")."""

from __future__ import annotations

import warp as wp


def resolve_device(device: str | None = None) -> str:
    """Return ``device`` or, when None, "cuda" if a CUDA device is present, else "cpu"."""
    wp.init()
    if device is None:
        return "cuda" if wp.get_cuda_device_count() > 0 else "cpu"
    return str(wp.get_device(device))
