"""Device selection: every public function takes ``device=`` ("cpu", "cuda", "cuda:1")."""

from __future__ import annotations

from typing import Callable

import warp as wp

from .errors import BimanwarpError


def resolve_device(device: str | None = None) -> str:
    """Return ``device`` in Warp's canonical spelling ("cpu", "cuda:0", ...) or, when None, the
    first CUDA device if one is present, else "cpu"."""
    wp.init()
    if device is None:
        return str(wp.get_device("cuda")) if wp.get_cuda_device_count() > 0 else "cpu"
    if str(device).startswith("cuda") and wp.get_cuda_device_count() == 0:
        raise BimanwarpError(f"device {device!r} requested but no CUDA device is available (use --device cpu)")
    try:
        return str(wp.get_device(device))
    except Exception:
        have = ["cpu"] + [str(d) for d in wp.get_cuda_devices()]
        raise BimanwarpError(f"unknown or unavailable device {device!r} (available: {', '.join(have)})") from None


def host_device() -> str:
    """Where small one-off host-side jobs run (USD posing, mesh checks): "cpu" when Warp's CPU
    backend is there, else the default device (a GPU-only Warp install has no CPU compiler)."""
    wp.init()
    return "cpu" if wp.is_cpu_available() else resolve_device(None)


def quiet_warp() -> None:
    """Silence Warp's per-module load messages (Warp >= 1.11: log_level; older: quiet)."""
    if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):
        wp.config.log_level = wp.LOG_WARNING
    else:  # pragma: no cover - older Warp
        wp.config.quiet = True


def kernel_times(run: Callable[[], None], n: int) -> dict[str, float]:
    """Warp's per-kernel CUDA timing of ``run()``, which performs ``n`` steps: ms per step of each
    kernel, dearest first (launches inside a replayed CUDA graph are not seen: run it without)."""
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN)
    run()
    acc: dict[str, float] = {}
    for r in wp.timing_end():
        acc[r.name] = acc.get(r.name, 0.0) + r.elapsed / n
    return dict(sorted(acc.items(), key=lambda kv: -kv[1]))


def _warp_core(name: str):
    """A function of Warp's native library by name, or None (another Warp)."""
    runtime = getattr(getattr(getattr(wp, "_src", None), "context", None), "runtime", None)
    return getattr(getattr(runtime, "core", None), name, None)


def graph_memory(device: str) -> int | None:
    """Bytes of ``device``'s graph memory in use: what live captured graphs allocated inside themselves, in CUDA's graph
    memory pool (apart from Warp's). What destroyed graphs leave reserved there is not counted; it stays out of other
    allocations' reach until :func:`release_graph_memory`. None on the CPU, or where this Warp has no binding for it."""
    wp.init()
    dev = wp.get_device(device)
    get = _warp_core("wp_cuda_device_get_graph_mem_current")
    if not dev.is_cuda or get is None:
        return None
    return int(get(dev.ordinal))


def release_graph_memory(device: str) -> None:
    """Give the graph memory of graphs no longer referenced back to ``device``. This collects Python's garbage (a graph
    held in a reference cycle), waits for the device, lets CUDA's callback for each destroyed graph arrive (it runs on a
    CUDA thread), waits again (Warp frees deferred allocations there), and trims CUDA's graph memory pool: the sequence
    of Warp's own graph-memory test. A no-op on the CPU."""
    wp.init()
    dev = wp.get_device(device)
    if not dev.is_cuda:
        return
    import gc
    import time

    gc.collect()
    wp.synchronize_device(dev)
    time.sleep(0.1)
    wp.synchronize_device(dev)
    trim = _warp_core("wp_cuda_device_graph_mem_trim")
    if trim is not None:
        trim(dev.ordinal)
