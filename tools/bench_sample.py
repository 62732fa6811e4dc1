"""BimanGrasp-DDPM sampling throughput, including the 100-step energy post-process: one JSON line.

For each sampler (``ddpm``: the full T-step ancestral chain; ``ddim``: ``--ddim-steps``
deterministic steps) and each n: one untimed warm-up call (kernel compilation, cuDNN/cuBLAS
set-up), then ``--repeat`` timed calls of ``bimanwarp.ddpm.sample.sample_grasps`` on the demo
object. grasps/s = n / (sampling + post-process); the post-process (nearest contacts, then 100
low-temperature MALA steps of the synthesis energy, on Warp) is always included unless
``--post-steps 0``. Checkpoint loading is outside the timed region.

Without ``--ckpt`` the network has its initial (untrained) weights: the arithmetic per step is
the same, so the timing holds, but the grasps are not meaningful; the JSON says which.

    python tools/bench_sample.py --ckpt ckpt/                  # CUDA: n = 64, 1024, 8192
    python tools/bench_sample.py --device cpu --n 8 --samplers ddim --ddim-steps 10
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import warp as wp


def untrained_checkpoint(folder: Path, x_dim: int, n_points: int) -> Path:
    """A checkpoint of the default architecture with its initial weights (timing only)."""
    import torch

    from bimanwarp.ddpm.train import CKPT_FORMAT, ModelConfig, TrainConfig

    torch.manual_seed(0)
    mc = ModelConfig()
    model = mc.build(x_dim)
    ck = {"format": CKPT_FORMAT, "model": model.state_dict(), "step": 0, "losses": [], "x_dim": x_dim,
          "model_config": asdict(mc), "train_config": asdict(replace(TrainConfig(), n_points=n_points)),
          "train_objects": [], "test_objects": [], "n_train_grasps": 0}
    path = folder / "untrained.pt"
    torch.save(ck, path)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", default=None, help="trained checkpoint (file or folder); default: untrained weights, timing only")
    ap.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if present)")
    ap.add_argument("--n", default=None, help="comma-separated sample counts (default 64,1024,8192 on CUDA, 8 on CPU)")
    ap.add_argument("--samplers", default="ddim,ddpm", help="comma-separated: ddpm, ddim")
    ap.add_argument("--ddim-steps", type=int, default=50)
    ap.add_argument("--post-steps", type=int, default=None, help="energy post-process steps (default: POSTPROCESS.steps = 100)")
    ap.add_argument("--repeat", type=int, default=1, help="timed calls per (sampler, n); the best is reported")
    args = ap.parse_args(argv)

    from bimanwarp.device import quiet_warp, resolve_device

    quiet_warp()
    wp.init()
    device = resolve_device(args.device)
    cuda = wp.get_device(device).is_cuda
    ns = [int(v) for v in (args.n or ("64,1024,8192" if cuda else "8")).split(",")]

    import torch

    from bimanwarp.assets import demo_scene_path
    from bimanwarp.ddpm.sample import POSTPROCESS, sample_grasps
    from bimanwarp.hand import HandPair
    from bimanwarp.optimize import clean_mask
    from bimanwarp.usd import load_scene_objects

    hands = HandPair(device=device)
    obj = load_scene_objects(demo_scene_path())[0]
    post = POSTPROCESS if args.post_steps is None else (None if args.post_steps == 0 else replace(POSTPROCESS, steps=args.post_steps))
    tmp = tempfile.TemporaryDirectory()
    ckpt = args.ckpt or untrained_checkpoint(Path(tmp.name), hands.pose_dim, 2048)

    rows = []
    for sampler in args.samplers.split(","):
        for n in ns:
            sample_grasps(obj, n, ckpt, device=device, sampler=sampler, ddim_steps=args.ddim_steps, seed=1, post=post, hands=hands)
            best = None
            for r in range(args.repeat):
                wp.synchronize_device(device)
                t0 = time.perf_counter()
                gs, t = sample_grasps(obj, n, ckpt, device=device, sampler=sampler, ddim_steps=args.ddim_steps, seed=2 + r, post=post, hands=hands)
                wall = time.perf_counter() - t0
                if best is None or t["grasps_per_s"] > best[1]["grasps_per_s"]:
                    best = (gs, t, wall)
            gs, t, wall = best
            rows.append({"sampler": sampler, "denoise_steps": args.ddim_steps if sampler == "ddim" else 1000, "n": n,
                         "sample_s": round(t["sample_s"], 4), "postprocess_s": round(t["postprocess_s"], 4),
                         "grasps_per_s": round(t["grasps_per_s"], 1), "wall_s_incl_ckpt_load": round(wall, 3),
                         "kept": len(gs), "clean_fraction": round(float(clean_mask(gs.terms).mean()), 4) if len(gs) else 0.0})
            print(json.dumps(rows[-1]), file=sys.stderr)
    gpu = wp.get_device(device).name if cuda else platform.processor() or platform.machine()
    print(json.dumps({"bench": "sample", "device": device, "gpu": gpu, "torch": torch.__version__, "warp": wp.config.version,
                      "weights": "trained" if args.ckpt else "untrained (timing only)", "checkpoint": str(args.ckpt) if args.ckpt else None,
                      "post_steps": post.steps if post is not None else 0, "object": obj.name, "results": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
