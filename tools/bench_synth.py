#!/usr/bin/env python3
"""Synthesis throughput: one JSON line on stdout.

    python tools/bench_synth.py                               # CUDA: B = 1k, 8k, 32k; CPU: B = 16
    python tools/bench_synth.py --device cpu --batches 16 --steps 20

On the demo object, for each device and batch B: initialize, run ``--warmup`` MALA steps
(module loading and, on CUDA, graph capture), then time ``--steps`` steps twice: right after
the warm-up ("early": hands still approaching, cheap culling) and after ``--settle`` more
steps ("late": hands on the object, the dearest phase). grasps/s at 10,000 steps uses the
late window, so it is a lower bound for a full run. Peak device memory is Warp's mempool
high-water mark (CUDA) divided by B. ``--profile N`` (CUDA) adds ``kernel_ms_per_step``: Warp's
per-kernel timing over N more steps run without the CUDA graph.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import warp as wp

from bimanwarp.assets import demo_scene_path
from bimanwarp.config import DEFAULT
from bimanwarp.device import kernel_times, quiet_warp
from bimanwarp.energy import Energy
from bimanwarp.hand import HandPair
from bimanwarp.init import initialize
from bimanwarp.optimize import MalaOptimizer
from bimanwarp.usd import load_scene_objects


def timed_steps(opt: MalaOptimizer, n: int, device: str) -> float:
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    opt.step(n)
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) / n


def kernel_profile(opt: MalaOptimizer, n: int) -> dict[str, float]:
    """ms per step of each kernel (forward / backward) over n steps, CUDA graph off."""
    graph, opt._graph, use = opt._graph, None, opt.use_graph
    opt.use_graph = False
    times = kernel_times(lambda: opt.step(n), n)
    opt._graph, opt.use_graph = graph, use
    return times


def bench(obj, device: str, batch: int, steps: int, warmup: int, settle: int, profile: int = 0) -> dict:
    is_cuda = wp.get_device(device).is_cuda
    if is_cuda:
        wp.synchronize_device(device)
        base = wp.get_mempool_used_mem_current(device)
    t0 = time.perf_counter()
    hands = HandPair(device=device)
    energy = Energy(obj, hands)
    pose, contacts = initialize(obj, hands, batch, seed=0)
    t_init = time.perf_counter() - t0
    opt = MalaOptimizer(energy, pose, contacts, seed=0)
    opt.step(warmup)
    early = timed_steps(opt, steps, device)
    opt.step(settle)
    late = timed_steps(opt, steps, device)
    rec = {
        "device": device,
        "gpu": wp.get_device(device).name if is_cuda else None,
        "batch": batch,
        "timed_steps": steps,
        "init_s": t_init,
        "ms_per_step_early": early * 1e3,
        "ms_per_step_late": late * 1e3,
        "grasps_per_s_at_10k_steps": batch / (late * 10000),
        # --steps 5000: the first half of the same schedule, same validation outcome on 128 of
        # 128 CPU grasps (README "Grasp quality", item 6)
        "grasps_per_s_at_5k_steps": batch / (late * 5000),
        # the default synthesis: oversample x chains per returned grasp, steps each (2 x 5,000:
        # the chain-steps of the 10,000-step figure); measured per chain, as every figure here
        "grasps_per_s_default": batch / (late * DEFAULT.mala.steps * DEFAULT.mala.oversample),
        "cuda_graph": opt._graph is not None,
        "mean_energy_after": opt.stats().mean_energy,
        "steps_run": opt.steps_done,
    }
    if is_cuda:
        high = wp.get_mempool_used_mem_high(device) - base
        rec["peak_mem_bytes_per_grasp"] = high / batch
        if profile > 0:
            rec["kernel_ms_per_step"] = kernel_profile(opt, profile)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", action="append", help="repeatable; default: every CUDA device, else cpu")
    ap.add_argument("--batches", help="comma-separated (default: 1000,8000,32000 on CUDA, 16 on CPU)")
    ap.add_argument("--steps", type=int, help="timed steps per window (default 500 on CUDA, 20 on CPU)")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--settle", type=int, help="steps between the two windows (default 1500 on CUDA, 100 on CPU)")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="CUDA: per-kernel ms per step over N more steps")
    args = ap.parse_args()
    quiet_warp()
    wp.init()
    devices = args.device or ([str(d) for d in wp.get_cuda_devices()] or ["cpu"])
    obj = load_scene_objects(demo_scene_path())[0]
    results = []
    for dev in devices:
        cuda = wp.get_device(dev).is_cuda
        batches = args.batches or ("1000,8000,32000" if cuda else "16")
        for b in (int(x) for x in batches.split(",")):
            wp.set_mempool_release_threshold(dev, 0) if cuda else None
            results.append(bench(obj, dev, b, args.steps or (500 if cuda else 20), args.warmup, args.settle if args.settle is not None else (1500 if cuda else 100),
                                 args.profile))
            print(json.dumps(results[-1]), flush=True, file=__import__("sys").stderr)
    print(json.dumps({"bench": "synth", "object": obj.name, "warp": wp.__version__, "cpu": platform.machine(), "cpu_cores": os.cpu_count(), "results": results}))


if __name__ == "__main__":
    main()
