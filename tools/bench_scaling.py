#!/usr/bin/env python3
"""Scaling of `bimanwarp dataset --ray` from 1 to N workers: one JSON line on stdout.

    python tools/bench_scaling.py --objects library:40 --grasps 500 --workers 1,2 --validate   # a multi-GPU machine
    python tools/bench_scaling.py --objects library:4 --grasps 2 --steps 5 --workers 1,2 --device cpu   # CPU smoke run

For each worker count N the same dataset job runs into its own folder on a local Ray cluster
(one worker per GPU on CUDA, N CPU workers with ``--device cpu``); reported: wall seconds,
grasps/s (validated grasps/s with ``--validate``), scaling efficiency rate_N / (N rate_1), and
checks that every run's shards are complete (every object once in the manifest), do not overlap,
and are byte-identical across worker counts.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="library:40")
    ap.add_argument("--grasps", type=int, default=500)
    ap.add_argument("--steps", type=int, default=None, help="MALA steps (default 10000)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--device", default=None, help="cpu, or default: one worker per GPU")
    ap.add_argument("--validate", action="store_true")
    ap.add_argument("--out", default=None, help="folder for the runs (default: a temp folder)")
    args = ap.parse_args()

    import ray

    from bimanwarp.dataset import lift_validator, read_manifest, run_dataset
    from bimanwarp.device import quiet_warp

    quiet_warp()
    counts = [int(x) for x in args.workers.split(",")]
    root = Path(args.out or tempfile.mkdtemp(prefix="bimanwarp-scaling-"))
    cpu = args.device == "cpu"
    ray.init(num_cpus=max(counts) if cpu else None, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
    gpus = int(ray.cluster_resources().get("GPU", 0))
    runs, shard_sets = [], []
    try:
        for n in counts:
            if not cpu and n > gpus:
                raise SystemExit(f"{n} workers asked for, the cluster has {gpus} GPUs")
            out = root / f"w{n}"
            t0 = time.perf_counter()
            s = run_dataset(args.objects, args.grasps, out, steps=args.steps, device=args.device,
                            validate_fn=lift_validator(device=args.device) if args.validate else None,
                            ray_address="auto", ray_workers=n)
            wall = time.perf_counter() - t0
            m = read_manifest(out)
            names = sorted(m["objects"])
            shards = {k: v["shard_sha256"] for k, v in m["objects"].items()}
            shard_sets.append(shards)
            runs.append({
                "workers": n, "wall_s": wall, "objects": len(names), "grasps": s.grasps, "failed": len(s.failed),
                "grasps_per_s": s.grasps / wall, "success_rate": s.success_rate,
                "complete": sorted(s.names) == names and len(set(m["objects"][k]["shard"] for k in names)) == len(names),
            })
    finally:
        ray.shutdown()
    base = runs[0]["grasps_per_s"] / runs[0]["workers"]
    for r in runs:
        r["scaling_efficiency"] = r["grasps_per_s"] / (r["workers"] * base)
    print(json.dumps({
        "bench": "scaling", "objects": args.objects, "grasps_per_object": args.grasps, "steps": args.steps,
        "validate": args.validate, "device": args.device or "cuda", "gpus": gpus, "runs": runs,
        "identical_shards_across_runs": all(s == shard_sets[0] for s in shard_sets),
    }))


if __name__ == "__main__":
    main()
