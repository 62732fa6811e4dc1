#!/usr/bin/env python3
"""FK throughput of the batched two-hand model: one JSON line on stdout.

    python tools/bench_fk.py                       # every device present, B = 1k, 16k, 64k
    python tools/bench_fk.py --device cpu --batches 1000

For each device and batch size B it times ``HandPair.forward`` (link transforms + all
points: contact candidates, keypoints, surface points of both hands) and, with ``--grad``
(default on), forward + ``wp.Tape`` backward to the pose, every point's adjoint seeded with ones. Throughput = hand pairs per second.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import warp as wp

from bimanwarp.device import quiet_warp
from bimanwarp.hand import HandPair


def bench(device: str, batch: int, min_time: float, grad: bool) -> dict:
    hp = HandPair(device=device)
    pose = wp.array(hp.random_pose(batch, seed=0), dtype=float, device=device, requires_grad=grad)
    state = hp.allocate(batch, requires_grad=grad)
    n_points = sum(hp.n_points(n) for n in HandPair.POINT_SETS)

    def timed(fn):
        fn()  # compile + warm up
        wp.synchronize_device(device)
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            if n >= 3 and time.perf_counter() - t0 > min_time:
                wp.synchronize_device(device)
                if time.perf_counter() - t0 > min_time:
                    break
        return (time.perf_counter() - t0) / n

    rec = {"device": device, "batch": batch, "points_per_pair": 2 * n_points, "links_per_pair": 2 * hp.n_bodies}
    dt = timed(lambda: hp.forward(pose, state))
    rec.update(fk_ms=dt * 1e3, fk_pairs_per_s=batch / dt)
    if grad:
        # seed every point's adjoint with ones (no loss kernel: a scalar sum would time B x points
        # float atomics on one address, not FK)
        seeds = {getattr(state, name): wp.ones(getattr(state, name).shape, dtype=wp.vec3, device=device) for name in HandPair.POINT_SETS}

        def fwd_bwd():
            tape = wp.Tape()
            with tape:
                hp.forward(pose, state)
            tape.backward(grads=seeds)
            tape.zero()

        dt = timed(fwd_bwd)
        rec.update(fk_grad_ms=dt * 1e3, fk_grad_pairs_per_s=batch / dt)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", action="append", help="repeatable; default: cpu and every CUDA device")
    ap.add_argument("--batches", default="1000,16000,64000")
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds of timed calls per point")
    ap.add_argument("--no-grad", dest="grad", action="store_false")
    ap.add_argument("--skip-cpu-above", type=int, default=None, help="skip CPU batches larger than this")
    args = ap.parse_args()
    quiet_warp()
    wp.init()
    devices = args.device or ((["cpu"] if wp.is_cpu_available() else []) + [str(d) for d in wp.get_cuda_devices()])
    results = []
    for dev in devices:
        for b in (int(x) for x in args.batches.split(",")):
            if dev == "cpu" and args.skip_cpu_above and b > args.skip_cpu_above:
                continue
            results.append(bench(dev, b, args.min_time, args.grad))
    gpus = [wp.get_device(d).name for d in devices if d.startswith("cuda")]
    print(json.dumps({
        "bench": "fk",
        "warp": wp.__version__,
        "gpu": gpus[0] if gpus else None,
        "cpu": platform.processor() or platform.machine(),
        "cpu_cores": os.cpu_count(),
        "results": results,
    }))


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
