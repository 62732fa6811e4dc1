#!/usr/bin/env python3
"""Scaling of `bimanwarp dataset --ray` from 1 to N workers: one JSON line on stdout.

    python tools/bench_scaling.py --objects library:40 --grasps 500 --workers 1,2 --validate   # a multi-GPU machine
    python tools/bench_scaling.py --objects library:4 --grasps 2 --steps 5 --workers 1,2 --device cpu   # CPU smoke run

For each worker count N the same dataset job runs into its own new folder on a local Ray cluster
(one worker per GPU on CUDA, N CPU workers with ``--device cpu``); reported: wall seconds,
grasps/s (validated grasps/s with ``--validate``) of the grasps that run synthesized itself,
scaling efficiency rate_N / (N rate_1), and checks that every run's shards are complete (every
object once in the manifest, each shard read back and matching its entry -- grasp count, hashes --
with the requested grasps), do not overlap, and are byte-identical across worker counts.

Before the timed runs an untimed warm-up (1 grasp, 2 steps per object, as many workers as the
largest count, ``warmup_s``) fills the disk caches every run shares -- object repair and CoACD
pieces (up to ~40 s an object), Warp's compiled kernels -- so that the first timed run does not
pay for them and inflate the efficiency of the later ones (``--no-warmup``: skip it, e.g. when
``tools/prewarm_cache.py`` ran). Run folders that already exist are refused (they would resume).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def _all_requested(rec: dict, n: int) -> bool:
    """A manifest entry holds the n grasps asked for (non-finite ones dropped by synthesis counted as made)."""
    return int(rec["requested"]) == n and int(rec["grasps"]) + int(rec.get("dropped_nonfinite", 0)) == n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="library:40")
    ap.add_argument("--grasps", type=int, default=500)
    ap.add_argument("--steps", type=int, default=None, help="MALA steps (default: MalaConfig.steps, 5000)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--device", default=None, help="cpu, or default: one worker per GPU")
    ap.add_argument("--validate", action="store_true")
    ap.add_argument("--out", default=None, help="folder for the runs (default: a temp folder); its w<N> folders must not exist")
    ap.add_argument("--no-warmup", action="store_true", help="skip the untimed warm-up run that fills the shared caches")
    args = ap.parse_args()

    import ray

    from bimanwarp.dataset import lift_validator, read_manifest, run_dataset, verify_dataset
    from bimanwarp.device import quiet_warp

    quiet_warp()
    counts = [int(x) for x in args.workers.split(",")]
    root = Path(args.out or tempfile.mkdtemp(prefix="bimanwarp-scaling-"))
    taken = [str(root / f"w{n}") for n in counts if (root / f"w{n}").exists()]
    if taken:
        raise SystemExit(f"run folders exist already (a run there would resume, not be timed): {', '.join(taken)}")
    cpu = args.device == "cpu"
    ray.init(num_cpus=max(counts) if cpu else None, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
    gpus = int(ray.cluster_resources().get("GPU", 0))
    if not cpu and max(counts) > gpus:
        ray.shutdown()
        raise SystemExit(f"{max(counts)} workers asked for, the cluster has {gpus} GPUs")

    def validator():
        return lift_validator(device=args.device) if args.validate else None

    runs, shard_sets, warmup_s = [], [], None
    try:
        if not args.no_warmup:
            root.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            run_dataset(args.objects, 1, Path(tempfile.mkdtemp(prefix="warmup-", dir=root)), steps=2, device=args.device,
                        validate_fn=validator(), ray_address="auto", ray_workers=max(counts))
            warmup_s = time.perf_counter() - t0
        for n in counts:
            out = root / f"w{n}"
            t0 = time.perf_counter()
            s = run_dataset(args.objects, args.grasps, out, steps=args.steps, device=args.device, validate_fn=validator(),
                            ray_address="auto", ray_workers=n)
            wall = time.perf_counter() - t0
            m = read_manifest(out)
            names = sorted(m["objects"])
            shards = {k: v["shard_sha256"] for k, v in m["objects"].items()}
            shard_sets.append(shards)
            problems = {k: p for k, p in verify_dataset(out).items() if p}
            made = sum(int(m["objects"][k]["grasps"]) for k in s.done if k in m["objects"])  # this run's own grasps only
            runs.append({
                "workers": n, "wall_s": wall, "objects": len(names), "grasps": made, "failed": len(s.failed),
                "grasps_per_s": made / wall, "success_rate": s.success_rate,
                "complete": (sorted(s.names) == names and len(set(m["objects"][k]["shard"] for k in names)) == len(names)
                             and not problems and all(_all_requested(m["objects"][k], args.grasps) for k in names)),
                "shard_problems": problems,
            })
    finally:
        ray.shutdown()
    base = runs[0]["grasps_per_s"] / runs[0]["workers"]
    for r in runs:
        r["scaling_efficiency"] = r["grasps_per_s"] / (r["workers"] * base)
    print(json.dumps({
        "bench": "scaling", "objects": args.objects, "grasps_per_object": args.grasps, "steps": args.steps, "warmup_s": warmup_s,
        "validate": args.validate, "device": args.device or "cuda", "gpus": gpus, "runs": runs,
        "identical_shards_across_runs": all(s == shard_sets[0] for s in shard_sets),
    }))


if __name__ == "__main__":
    main()
