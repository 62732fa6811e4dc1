"""Every bimanwarp Warp kernel compiles for the GPU, checked on a machine without one.

Warp's wheel bundles NVRTC, so CUDA code generation and compilation run without a driver
(`wp.compile_aot_module(..., arch=...)`). This catches CUDA-only codegen errors (types, builtins
that exist on the CPU path only, register-heavy kernels NVRTC rejects) in CI, before a GPU run.
"""

import importlib
import pkgutil

import pytest
import warp as wp

# sm_90: H100 / H200, the GPUs the benchmarks target; sm_80: A100, the oldest datacentre class we claim.
ARCHS = (80, 90)


def _kernel_modules():
    import bimanwarp
    import bimanwarp.kernels

    for pkg in (bimanwarp, bimanwarp.kernels):
        for info in pkgutil.iter_modules(pkg.__path__):
            if info.name in ("cli", "view", "kernels") or info.ispkg:
                continue  # the CLI and the web viewer define no kernels
            importlib.import_module(f"{pkg.__name__}.{info.name}")
    import sys

    modules = {}
    for name, mod in list(sys.modules.items()):
        if not name.startswith("bimanwarp") or mod is None:
            continue
        for obj in vars(mod).values():
            if isinstance(obj, wp.Kernel) and obj.module.name.startswith("bimanwarp"):
                modules[obj.module.name] = obj.module
    return modules


def _nvrtc_archs():
    wp.init()
    from warp._src.context import runtime

    return set(runtime.nvrtc_supported_archs or ())


@pytest.mark.parametrize("arch", ARCHS)
def test_every_kernel_module_compiles_for_cuda(arch, tmp_path):
    if arch not in _nvrtc_archs():
        pytest.skip(f"this Warp build has no NVRTC for sm_{arch}")
    modules = _kernel_modules()
    # the FK, SDF, energy, MALA, penetration-check and contact-reuse kernels at least
    for expected in ("fk", "sdf", "energy_terms", "mala", "penetration_check", "contact_reuse"):
        assert f"bimanwarp.kernels.{expected}" in modules, sorted(modules)
    for name, module in sorted(modules.items()):
        paths = wp.compile_aot_module(module, arch=arch, module_dir=tmp_path / name, use_ptx=True)
        assert paths and all(p.exists() and p.stat().st_size > 0 for p in paths), name
