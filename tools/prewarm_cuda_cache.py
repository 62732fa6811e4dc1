"""Fill Warp's kernel cache with CUDA binaries on a machine without a GPU, by running a job on the CPU.

A fresh GPU machine spends ~130-200 s compiling the CUDA kernels of MuJoCo-Warp, Newton and bimanwarp before its
first validation (docs/experiments_gpu). Warp's NVRTC compiles for any architecture without a GPU
(``wp.compile_aot_module``), and Warp names each cached binary by the module's content hash for the block size it is
launched with, so the binaries a CPU run's modules would have on CUDA can be made here and carried over:

    python tools/prewarm_cuda_cache.py --arch 90 --out /tmp/wc -- tools/bench_validate.py --device cpu --batch 2 \\
        --variant screen_substeps=6,screen_capacity=0.09,hessian=one_tile

runs the script after ``--`` (``-m package.module`` also works) on the CPU and, every time a Warp module is loaded for a
CPU launch, compiles the same module for ``sm_<arch>`` (CUBIN, what Warp picks when the GPU's driver is older than
Warp's CUDA toolkit, as on the lent H100s: driver 580 / CUDA 13.0 against Warp 1.20's 13.4; ``--ptx`` for PTX instead)
at the block size a CUDA launch of it would use (the launch's ``block_dim``, else the module's; both where they differ).
At the end it compiles every other module Warp knows at its own block size, and copies the module folders that hold a
CUDA binary into ``--out`` (default: only report them) as ``OUT/<Warp version>/<module>/``, the layout under Warp's
``~/.cache/warp``: ``tar -C OUT -cf - .`` unpacked there on the GPU machine (tools/device_stage.sh PREWARM=1 packs it
for tools/device_session.sh callwc).

A module whose kernels differ on CUDA (MuJoCo-Warp picks some block sizes and fused kernels by device, SM count and
number of worlds) gets another hash there and is compiled on the GPU as before: nothing wrong can be loaded, as the
hash names the content. The last line printed is a JSON summary (modules compiled, seconds, folders copied).
"""

from __future__ import annotations

import argparse
import json
import os
import runpy
import shutil
import sys
import threading
import time

import warp as wp


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        raise SystemExit("usage: prewarm_cuda_cache.py [--arch 90] [--ptx] [--out DIR] -- script.py|-m module [args...]")
    cut = argv.index("--")
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arch", type=int, default=90, help="CUDA architecture (90: H100 / H200)")
    ap.add_argument("--ptx", action="store_true", help="PTX instead of CUBIN")
    ap.add_argument("--out", default=None, help="copy the module folders holding a CUDA binary here")
    args = ap.parse_args(argv[:cut])
    job = argv[cut + 1:]
    if not job:
        raise SystemExit("nothing to run after --")

    wp.init()
    from warp._src import context as ctx

    ext = f".sm{args.arch}.{'ptx' if args.ptx else 'cubin'}"
    done: set[tuple[str, bytes]] = set()
    stats = {"modules": 0, "compiled": 0, "cached": 0, "failed": 0, "seconds": 0.0}
    errors: list[str] = []
    local = threading.local()
    lock = threading.RLock()

    def compile_cuda(module, block_dim: int) -> None:
        with lock:
            try:
                key = (module.name, module.get_module_hash(block_dim))
            except Exception as e:  # a module that cannot even hash would not run on CUDA either
                stats["failed"] += 1
                errors.append(f"{module.name}: {type(e).__name__}: {e}")
                return
            if key in done:
                return
            done.add(key)
            t = time.perf_counter()
            try:
                compiled = module._compile(None, None, output_arch=args.arch, use_ptx=args.ptx,
                                           options=module.resolved_options[block_dim])
            except Exception as e:
                stats["failed"] += 1
                errors.append(f"{module.name} (block_dim {block_dim}): {type(e).__name__}: {str(e)[:200]}")
                return
            stats["seconds"] += time.perf_counter() - t
            stats["modules"] += 1
            stats["compiled" if compiled else "cached"] += 1

    resolve = ctx._resolve_launch_block_dim

    def resolve_hook(device, block_dim, **kw):
        # the block size a CUDA launch would load the module with (Warp's own rule for CUDA devices)
        local.cuda_block_dim = int(block_dim) if block_dim is not None and int(block_dim) > 0 else 256
        return resolve(device, block_dim, **kw)

    load = ctx.Module.load

    def load_hook(self, device, block_dim=None, *a, **kw):
        out = load(self, device, block_dim, *a, **kw)
        dev = ctx.runtime.get_device(device)
        if dev.is_cpu and not a and not kw:
            for bd in {self.options["block_dim"], getattr(local, "cuda_block_dim", None) or self.options["block_dim"]}:
                compile_cuda(self, bd)
        local.cuda_block_dim = None
        return out

    ctx._resolve_launch_block_dim = resolve_hook
    ctx.Module.load = load_hook
    t0 = time.perf_counter()
    rc = 0
    sys.argv = list(job) if job[0] != "-m" else job[1:]
    try:
        if job[0] == "-m":
            runpy.run_module(job[1], run_name="__main__", alter_sys=True)
        else:
            sys.path.insert(0, os.path.dirname(os.path.abspath(job[0])))
            runpy.run_path(job[0], run_name="__main__")
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        ctx._resolve_launch_block_dim = resolve
        ctx.Module.load = load
    run_s = time.perf_counter() - t0
    for module in list(ctx.user_modules.values()):
        if module.kernels:
            compile_cuda(module, module.options["block_dim"])

    cache = wp.config.kernel_cache_dir
    folders = sorted(d for d in os.listdir(cache)
                     if os.path.isdir(os.path.join(cache, d)) and any(f.endswith(ext) for f in os.listdir(os.path.join(cache, d))))
    size = sum(os.path.getsize(os.path.join(cache, d, f)) for d in folders for f in os.listdir(os.path.join(cache, d)))
    if args.out:
        for d in folders:
            dst = os.path.join(args.out, os.path.basename(os.path.normpath(cache)), d)
            os.makedirs(dst, exist_ok=True)
            for f in os.listdir(os.path.join(cache, d)):
                # the CUDA binary and its metadata; not the CPU object code
                if f.endswith((ext, ".meta")):
                    shutil.copy2(os.path.join(cache, d, f), dst)
    for e in errors[:20]:
        print("prewarm_cuda_cache: could not compile", e, file=sys.stderr)
    print(json.dumps({"job_rc": rc, "job_s": round(run_s, 1), "arch": args.arch, "format": ext.rsplit(".", 1)[1],
                      **{k: (round(v, 1) if isinstance(v, float) else v) for k, v in stats.items()},
                      "folders": len(folders), "bytes": size, "out": args.out, "cache": cache}))
    return 0 if rc == 0 else rc


if __name__ == "__main__":
    raise SystemExit(main())
