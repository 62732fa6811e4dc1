"""Warp kernels of bimanwarp, grouped by concern (importable as ``bimanwarp.kernels``)."""
