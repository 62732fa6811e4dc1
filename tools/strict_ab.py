"""Strict (or paper) protocol on N grasps of a file (the first, or from --start), with LiftProtocol overrides: prints one JSON line.

Used for A/B runs across simulator stacks: run the same command under two PYTHONPATHs (e.g. an older
newton / mujoco-warp installed with ``pip install --no-deps --target DIR``) and compare the per-grasp
verdicts. Besides the verdicts it reports how well the finger drives track their PD targets in the first
grasp's six worlds (``--track``): mean and largest |q - target| over the hand joints after every control
step of the squeeze, and how many joint-steps sit at the torque limit.

    python tools/strict_ab.py grasps.npz --n 24 --device cpu [--protocol strict] [--variant substeps=16]
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("grasps", help="a .npz written by synth/sample")
    ap.add_argument("--n", type=int, default=24, help="the first N grasps (default 24)")
    ap.add_argument("--start", type=int, default=0, help="skip the first START grasps (then --n of the rest)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--protocol", choices=("paper", "strict"), default="strict")
    ap.add_argument("--variant", default="base", metavar="KEY=VALUE[,KEY=VALUE]", help="LiftProtocol overrides")
    ap.add_argument("--track", action="store_true", help="also the drives' tracking of their targets (first grasp)")
    args = ap.parse_args(argv)

    import dataclasses

    import mujoco_warp
    import newton
    import warp as wp

    from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION, parse_overrides
    from bimanwarp.grasps import GraspSet
    from bimanwarp.validate import validate

    wp.config.quiet = True
    base = STRICT_VALIDATION if args.protocol == "strict" else DEFAULT_VALIDATION
    over, = parse_overrides(args.variant, type(base.lift))  # "base": none
    cfg = dataclasses.replace(base, lift=dataclasses.replace(base.lift, **over))
    gs = GraspSet.load_npz(args.grasps)
    obj = gs.object_model()
    if not 0 <= args.start < len(gs):
        raise SystemExit(f"--start must be in [0, {len(gs)}), got {args.start}")
    sub = gs.select(np.arange(args.start, min(args.start + args.n, len(gs))))
    t0 = time.perf_counter()
    res = validate(obj, sub, cfg=cfg, device=args.device)
    out = {
        "newton": newton.__version__, "mujoco_warp": getattr(mujoco_warp, "__version__", "?"), "protocol": args.protocol,
        "variant": over, "start": args.start, "n": len(sub), "passed": int(res.success.sum()), "success": res.success.astype(int).tolist(),
        "failures": res.summary()["failures"], "seconds": round(time.perf_counter() - t0, 1),
        "max_displacement_mm": np.round(1000 * res.displacement.max(axis=1), 1).tolist(),
    }
    if args.track:
        out["tracking"] = tracking(obj, sub, cfg, args.device)
    print(json.dumps(out))
    return 0


def tracking(obj, grasps, cfg, device) -> dict:
    """The first grasp's six worlds: |q - target| of the hand joints after each of the settle steps."""
    from bimanwarp.hand import HandPair
    from bimanwarp.validate import LiftTest, PenetrationChecker, _pose_array, closed_targets

    hands = HandPair(device=device)
    one = grasps.select(np.arange(1))
    pose = _pose_array(one, hands)
    lt = LiftTest(obj, hands, 1, cfg, device=device)
    lift = cfg.lift
    targets = None
    if lift.close_fingers > 0:
        targets = closed_targets(PenetrationChecker(obj, hands, cfg.penetration), pose, lift)  # validate()'s squeeze rule dispatch
    cols = np.concatenate(lt.hand_joint_coords)
    steps = max(1, lt.settle_steps) if lt._force is not None else 15
    err_mean, err_max, sat = [], [], []
    # step by step: run() with one control step at a time is not possible (it resets), so re-run growing prefixes
    for k in range(1, steps + 1):
        if lt._force is not None:
            lt.run(one, targets=targets, steps=0, settle_steps=k)
        else:
            lt.run(one, targets=targets, steps=k)
        q = lt.state_0.joint_q.numpy().reshape(lt.n_worlds, -1)[:, cols]
        tq = lt.control.joint_target_q.numpy().reshape(lt.n_worlds, -1)[:, cols]
        e = np.abs(q - tq)
        f = lt.solver.mjw_data.qfrc_actuator.numpy().reshape(lt.n_worlds, -1)
        err_mean.append(float(e.mean()))
        err_max.append(float(e.max()))
        sat.append(int((np.abs(f) >= lift.torque_limit * 0.999).sum()))
    return {"mean_abs_err": np.round(err_mean, 5).tolist(), "max_abs_err": np.round(err_max, 4).tolist(), "at_torque_limit": sat}


if __name__ == "__main__":
    sys.exit(main())
