"""Device selection: every public function takes ``device=`` ("cpu", "cuda", "cuda:1")."""

from __future__ import annotations

import warp as wp


def resolve_device(device: str | None = None) -> str:
    """Return ``device`` or, when None, "cuda" if a CUDA device is present, else "cpu"."""
    wp.init()
    if device is None:
        return "cuda" if wp.get_cuda_device_count() > 0 else "cpu"
    return str(wp.get_device(device))


def quiet_warp() -> None:
    """Silence Warp's per-module load messages (Warp >= 1.11: log_level; older: quiet)."""
    if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):
        wp.config.log_level = wp.LOG_WARNING
    else:  # pragma: no cover - older Warp
        wp.config.quiet = True
