#!/usr/bin/env python3
"""DDPM training speed: steps/s and grasps/s of ``bimanwarp.ddpm.train.train`` per batch size.

    python tools/bench_train.py                          # CUDA if present: batches 1024,4096,16384
    python tools/bench_train.py --device cpu --batch 64,256 --steps 20
    python tools/bench_train.py --data ds/ --amp         # a real dataset instead of random grasps
    python tools/bench_train.py --widths "512,256,128;1024,1024,1024"   # denoiser sizes, each at every batch

Runs the real training loop (``train``, a fresh checkpoint folder per batch size, checkpoints
and the loss plot only at the end) for ``--steps`` steps and times the steps after the first
``--warmup`` from its per-step callback. Without ``--data`` the grasps are random 62-D vectors
over ``--objects`` random point clouds: the arithmetic of a real run of that many objects (what
is learned does not matter here). Tells whether a step costs its arithmetic or its fixed
overhead: if steps/s hardly falls as the batch grows, a larger batch is nearly free. One JSON line.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None, help="torch device (default: cuda if available)")
    ap.add_argument("--batch", default=None, help="comma-separated batch sizes (default 1024,4096,16384 on CUDA, 64,256 on CPU)")
    ap.add_argument("--steps", type=int, default=None, help="steps per batch size (default 200 CUDA, 20 CPU)")
    ap.add_argument("--warmup", type=int, default=None, help="steps not timed (default 20 CUDA, 3 CPU)")
    ap.add_argument("--data", default=None, help="dataset folder (shards) to train on instead of random grasps")
    ap.add_argument("--objects", type=int, default=15, help="random point clouds without --data (default 15)")
    ap.add_argument("--points", type=int, default=2048, help="points per cloud (TrainConfig.n_points)")
    ap.add_argument("--log-every", type=int, default=None, help="TrainConfig.log_every: steps between loss read-backs (default 10)")
    ap.add_argument("--amp", action="store_true", help="bfloat16 autocast (CUDA), as tools/device_run.sh trains")
    ap.add_argument("--widths", default=None, help="';'-separated denoiser widths to time, each comma-separated (default: ModelConfig's)")
    args = ap.parse_args(argv)

    import torch

    from bimanwarp.ddpm.train import ObjectGrasps, TrainConfig, load_training_data, parse_widths, train
    from bimanwarp.errors import BimanwarpError

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    cuda = device.startswith("cuda")
    batches = [int(b) for b in (args.batch or ("1024,4096,16384" if cuda else "64,256")).split(",")]
    steps = args.steps or (200 if cuda else 20)
    warmup = args.warmup if args.warmup is not None else (20 if cuda else 3)
    base = TrainConfig()
    log_every = args.log_every or base.log_every
    if not 0 <= warmup < steps - log_every:
        raise SystemExit(f"--warmup must be in [0, steps - {log_every}) (losses are read every {log_every} steps), got {warmup} with {steps} steps")
    if args.data:
        data = load_training_data(args.data, args.points)
        source = args.data
    else:
        rng = np.random.default_rng(0)
        data = [ObjectGrasps(f"random_{i:03d}", rng.normal(0, 0.1, (args.points, 3)).astype(np.float32),
                             rng.normal(0, 1, (400, 62)).astype(np.float32), "random") for i in range(args.objects)]
        source = f"random: {args.objects} clouds x 400 grasps"
    try:
        widths = [parse_widths(w) for w in args.widths.split(";")] if args.widths else [base.model.widths]
    except BimanwarpError as e:
        raise SystemExit(f"bench_train: {e}") from None
    results = []
    for w, b in itertools.product(widths, batches):
        stamps: list[tuple[int, float]] = []  # (step, time) at the end of each loss window (train reads losses back every log_every steps)
        cfg = replace(base, steps=steps, batch=b, n_points=args.points, ckpt_every=10**9, amp=args.amp, test_fraction=0.0, log_every=log_every,
                      model=replace(base.model, widths=w))

        def tick(step, loss):
            if step % cfg.log_every == 0 or step == steps:
                if cuda:
                    torch.cuda.synchronize()
                stamps.append((step, time.perf_counter()))

        with tempfile.TemporaryDirectory(prefix="bimanwarp-bench-train-") as tmp:
            train(None, tmp, cfg, device=device, resume=False, progress=tick, data=data)
        s0, t0 = next((s, t) for s, t in stamps if s >= warmup)
        s1, t1 = stamps[-1]
        dt = (t1 - t0) / (s1 - s0)
        results.append({"widths": list(w), "batch": b, "steps_per_s": 1.0 / dt, "grasps_per_s": b / dt, "ms_per_step": 1e3 * dt})
        print(f"widths {w} batch {b}: {1.0 / dt:.1f} steps/s ({b / dt:.0f} grasps/s)", flush=True, file=sys.stderr)
    name = torch.cuda.get_device_name(device) if cuda else platform.processor() or platform.machine()
    print(json.dumps({"benchmark": "bench_train", "device": device, "device_name": name, "torch": torch.__version__,
                      "amp": bool(args.amp and cuda), "data": source, "points": args.points, "steps": steps, "warmup": warmup, "log_every": log_every,
                      "results": results}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
