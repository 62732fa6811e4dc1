#!/usr/bin/env python3
"""How precisely has a trained DDPM learned its data? A denoising test on validated dataset grasps.

    python tools/ddpm_precision.py --ckpt ckpt/ --data ds/ --object basin_001 --t0 20,100,300 [--n 12] [--device cuda]

The object's first ``--n`` successful grasps (its shard's validation) are noised to step t0 of
the schedule (q(x_t0 | x0)) and run back through the DDPM chain (``GraspDiffusion.denoise_from``);
printed per t0: the noise level, the median root-translation (mm) and joint (rad) error against
the starting grasps beside the same medians of the noise itself (what a chain that removed
nothing would leave), and -- unless ``--no-validate`` -- how many of them pass the paper protocol
raw and after the 100-step post-process. A model that has learned the grasps returns them nearer
than the noise put them; README "BimanGrasp-DDPM" has the numbers measured so far. One JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True, help="checkpoint file or folder")
    ap.add_argument("--data", required=True, help="dataset folder with the object's shard")
    ap.add_argument("--object", required=True, help="object name (a training object tests fit, a held-out one generalization)")
    ap.add_argument("--t0", default="20,100,300", help="comma-separated schedule steps")
    ap.add_argument("--n", type=int, default=12, help="successful grasps to use")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    ap.add_argument("--no-validate", action="store_true", help="errors only (no lift test)")
    args = ap.parse_args()

    import torch
    import warp as wp

    from bimanwarp.dataset import iter_shards
    from bimanwarp.ddpm.sample import postprocess
    from bimanwarp.ddpm.train import load_checkpoint
    from bimanwarp.device import quiet_warp, resolve_device
    from bimanwarp.errors import BimanwarpError
    from bimanwarp.hand import HandPair
    from bimanwarp.validate import validate

    quiet_warp()
    wdev = resolve_device(args.device)
    tdev = wdev if wdev.startswith("cuda") else "cpu"
    model, ck = load_checkpoint(args.ckpt, tdev)
    if model.kind != "ddpm":
        raise BimanwarpError(f"{args.ckpt}: a {model.kind} checkpoint; the denoising test runs a diffusion chain")
    sh = next(iter_shards(args.data, [args.object]))
    g = sh.grasps
    ok = sh.success
    if ok.sum() == 0:
        raise BimanwarpError(f"{args.object}: no successful grasps in its shard")
    pose = g.pose[ok][: args.n].astype(np.float32)
    n = len(pose)
    obj = g.object_model()
    pts, _ = obj.surface_points(ck["train_config"]["n_points"], seed=args.seed)
    hands = HandPair(device=wdev)
    gen = torch.Generator(device=tdev).manual_seed(args.seed)
    x0 = torch.tensor(pose, device=tdev)
    cloud = torch.tensor(pts, dtype=torch.float32, device=tdev)
    std = model.std.cpu().numpy().reshape(2, -1)  # per-dimension std of the training grasps (the normalization)
    rows = []
    for t0 in (int(t) for t in args.t0.split(",")):
        t_start = time.perf_counter()
        x = model.denoise_from(x0, cloud, t0, generator=gen).cpu().numpy()
        d = np.abs(x - pose).reshape(n, 2, -1)
        ab = float(model.alpha_bar[t0])
        sig = float(np.sqrt((1 - ab) / ab))
        # for reference, the same medians if the chain removed nothing: |noise| of x_t0 / sqrt(ab_t0) in physical units
        row = {"t0": t0, "noise_sigma": sig, "translation_err_mm": float(np.median(d[:, :, :3]) * 1e3),
               "joint_err_rad": float(np.median(d[:, :, 9:])), "noise_translation_mm": float(0.6745 * sig * np.median(std[:, :3]) * 1e3),
               "noise_joint_rad": float(0.6745 * sig * np.median(std[:, 9:])), "denoise_s": time.perf_counter() - t_start}
        if not args.no_validate:
            raw = validate(obj, x, hands, device=wdev)
            pp = postprocess(obj, hands, wp.array(x, dtype=wp.float32, device=wdev))
            post = validate(obj, pp["pose"], hands, device=wdev)
            row.update(raw_success=int(raw.success.sum()), raw_depth_mm=float(np.median(raw.penetration.total) * 1e3),
                       post_success=int(post.success.sum()), post_held=int(post.held.sum()),
                       post_depth_mm=float(np.median(post.penetration.total) * 1e3))
        rows.append(row)
    print(json.dumps({"tool": "ddpm_precision", "object": args.object, "grasps": n, "checkpoint_step": ck["step"],
                      "device": wdev, "results": rows}))


if __name__ == "__main__":
    main()
