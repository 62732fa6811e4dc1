#!/usr/bin/env python3
"""Does the DDPM post-process repair a grasp that is *nearly* right? A study without the network.

    python tools/postprocess_study.py --data ds/ --object basin_001 --n 24 --sigma 0,0.03,0.08 \\
        --variant base --variant step_size=2e-3,temperature=1e-2 [--device cuda]

The object's first ``--n`` successful dataset grasps (validated, so each holds) are perturbed by
Gaussian noise of ``sigma`` times the per-dimension std of all successful grasps of ``--data``
(the DDPM's normalization; sigma 0.030 / 0.079 / 0.34 are the schedule's sqrt((1 - a_t) / a_t) at
t = 5 / 20 / 100, i.e. what q(x_t | x_0) adds), then post-processed by each ``--variant``
(KEY=VALUE of :class:`~bimanwarp.config.MalaConfig` -- steps, step_size, temperature, ... -- or of
:class:`~bimanwarp.config.EnergyWeights` -- fc, dis, pen, ...; ``base`` = the post-process of
``bimanwarp sample``) and validated (paper protocol; every source and variant in one batched lift
test). Printed, one JSON line: per sigma the success of the perturbed grasps as they are, and per
variant the success, held count and median
penetration after the post-process, with the median distance it moved the root translations.
A post-process that cannot bring back grasps perturbed by a few millimetres cannot rescue
network samples either (README "BimanGrasp-DDPM"). ``--ckpt`` adds a row of ``--n`` samples of
that checkpoint for the object (``--sampler``), post-processed by the same variants.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset folder (its successful grasps set the noise scale)")
    ap.add_argument("--object", required=True, help="object whose successful grasps are perturbed")
    ap.add_argument("--n", type=int, default=24, help="successful grasps to use")
    ap.add_argument("--sigma", default="0,0.03,0.08", help="comma-separated noise levels (x per-dimension std); \"\" for none")
    ap.add_argument("--variant", action="append", default=None, metavar="KEY=VALUE[,KEY=VALUE]")
    ap.add_argument("--ckpt", default=None, help="also post-process n samples of this DDPM checkpoint")
    ap.add_argument("--sampler", default="ddpm", choices=("ddpm", "ddim"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    args = ap.parse_args()

    import warp as wp

    from bimanwarp.config import DEFAULT, EnergyWeights, MalaConfig, parse_overrides
    from bimanwarp.dataset import iter_shards
    from bimanwarp.ddpm.sample import POSTPROCESS, postprocess
    from bimanwarp.device import quiet_warp, resolve_device
    from bimanwarp.errors import BimanwarpError
    from bimanwarp.hand import HandPair
    from bimanwarp.validate import validate

    try:
        variants = [parse_overrides(v, MalaConfig, EnergyWeights) for v in (args.variant or ["base"])]
        sigmas = [float(s) for s in args.sigma.split(",") if s.strip()]
    except ValueError as e:
        raise SystemExit(f"postprocess_study: {e}") from None
    quiet_warp()
    dev = resolve_device(args.device)
    shards = {s.name: s for s in iter_shards(args.data)}
    if args.object not in shards:
        raise BimanwarpError(f"{args.data}: no finished object {args.object!r} in the manifest")
    std = np.concatenate([s.grasps.pose[s.success] for s in shards.values()]).std(axis=0)
    sh = shards[args.object]
    ok = sh.success
    if ok.sum() == 0:
        raise BimanwarpError(f"{args.object}: no successful grasps in its shard")
    pose0 = sh.grasps.pose[ok][: args.n].astype(np.float64)
    n = len(pose0)
    obj = sh.grasps.object_model()
    hands = HandPair(device=dev)
    rng = np.random.default_rng(args.seed)
    sources = [({"sigma": sg}, (pose0 + sg * std * rng.standard_normal(pose0.shape)).astype(np.float32)) for sg in sigmas]
    if args.ckpt:
        from bimanwarp.ddpm.sample import sample_grasps

        gs, _ = sample_grasps(obj, n, args.ckpt, device=dev, sampler=args.sampler, seed=args.seed, post=None, hands=hands)
        sources.append(({"ddpm": args.sampler, "checkpoint_step": gs.meta["checkpoint_step"]}, gs.pose.astype(np.float32)))
    # every source as it is and after every variant's post-process, then one batched lift test of them all
    blocks, posts = [], []
    for _, x in sources:
        blocks.append(x)
        for mala_over, w_over in variants:
            cfg = replace(POSTPROCESS, **mala_over)
            ecfg = replace(DEFAULT.energy, weights=replace(DEFAULT.energy.weights, **w_over))
            t0 = time.perf_counter()
            pp = postprocess(obj, hands, wp.array(x, dtype=wp.float32, device=dev), cfg, seed=args.seed, energy_cfg=ecfg)
            posts.append((pp["pose"], time.perf_counter() - t0))
            blocks.append(pp["pose"])
    res = validate(obj, np.concatenate(blocks).astype(np.float32), hands, device=dev)
    cuts = iter([slice(i, i + n) for i in range(0, len(blocks) * n, n)])  # the blocks' grasps in res, in order
    rows, post_iter = [], iter(posts)
    for label, x in sources:
        r = next(cuts)
        row = {**label, "raw_success": int(res.success[r].sum()), "raw_depth_mm": float(np.median(res.penetration.total[r]) * 1e3), "variants": []}
        if "sigma" in label:
            row["noise_translation_mm"] = float(np.median(np.abs(x - pose0).reshape(n, 2, -1)[:, :, :3]) * 1e3)
        for mala_over, w_over in variants:
            pose, post_s = next(post_iter)
            r = next(cuts)
            moved = np.linalg.norm((pose - x).reshape(n, 2, -1)[:, :, :3], axis=2)
            row["variants"].append({
                "variant": {**mala_over, **w_over}, "success": int(res.success[r].sum()), "held": int(res.held[r].sum()),
                "depth_mm": float(np.median(res.penetration.total[r]) * 1e3),
                "reasons": {k: int(c) for k, c in zip(*np.unique(res.reason[r], return_counts=True))},
                "moved_mm": float(np.median(moved) * 1e3), "post_s": post_s})
        rows.append(row)
    print(json.dumps({"tool": "postprocess_study", "object": args.object, "grasps": n, "device": dev, "results": rows}))


if __name__ == "__main__":
    main()
