"""Throughput of the lift test (full 6-trial paper protocol, or ``--protocol strict``) + penetration check.

Prints one JSON line: per batch size, validated grasps/s and world-steps/s (worlds x physics
steps per second of simulation), with the model build time apart (it is paid once per object
and chunk size). Grasps: ``--grasps file.npz`` (a GraspSet of the object) tiled to the batch
size, else a small set synthesized here on the device (``--synth-batch``, ``--synth-steps``) and
tiled, so that the contact load is that of real grasps.

    python tools/bench_validate.py                       # CUDA: 1k and 8k grasps; CPU: 2 grasps
    python tools/bench_validate.py --device cpu --batch 2

``--variant KEY=VALUE[,KEY=VALUE]`` (repeatable) times LiftProtocol overrides (or DecompositionConfig
ones, e.g. ``DecompositionConfig.threshold=0.1``: coarser CoACD pieces; ``threshold`` alone names both classes'
fields and is refused) one after the other on the same grasps, e.g.
``--variant base --variant tolerance=1e-6 --variant solver=cg``; every
result after the first names the fraction of grasps whose verdict (success) and per-trial hold
agree with the first one's; a variant after the first that fails records its ``error`` and the others run on. ``--profile N`` (CUDA) adds ``kernel_ms_per_control_step``: Warp's
per-kernel timing over N more control steps without the CUDA graph.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import asdict, replace

import numpy as np
import warp as wp


#: MuJoCo-Warp constants a variant may set for its own run (``mjw.NAME=INT``; an experiment, not a bimanwarp setting):
#: ``H_ONE_TILE_MAX`` is the largest nv whose Newton Hessian MuJoCo-Warp factors as one tile (48); the hands and the
#: object have nv = 50, so 52 moves them from the blocked Cholesky on 64 x 64 to the one-tile one on 52 x 52 (on the
#: CPU the same motion to float round-off) -- what ``LiftProtocol.hessian`` "one_tile" does (``--variant hessian=one_tile``)
MJW_CONSTANTS = ("H_ONE_TILE_MAX",)
#: ``mjw.block_dim.NAME=INT``: a field of MuJoCo-Warp's ``BlockDim`` (threads per block of a tiled kernel, e.g.
#: ``update_gradient_cholesky_blocked`` 32, ``update_gradient_JTDAJ_sparse`` 128, ``linesearch_iterative`` 32), set on the
#: variant's built models (the lift test's and the screen's companion) before the first step captures their graphs
BLOCK_DIM_PREFIX = "block_dim."
#: the keyword arguments of bimanwarp.validate.validate a variant may set (``validate.NAME=True|False``)
VALIDATE_ARGS = ("skip_penetrating",)


def _block_dims() -> set[str]:
    import dataclasses

    from mujoco_warp._src.types import BlockDim

    return {f.name for f in dataclasses.fields(BlockDim)}


def split_mjw(mjw: dict) -> tuple[dict, dict]:
    """A variant's ``mjw.`` entries -> (:data:`MJW_CONSTANTS` set while it runs, ``BlockDim`` fields by name)."""
    consts = {k: v for k, v in mjw.items() if not k.startswith(BLOCK_DIM_PREFIX)}
    return consts, {k[len(BLOCK_DIM_PREFIX):]: v for k, v in mjw.items() if k.startswith(BLOCK_DIM_PREFIX)}


def parse_variant(text: str) -> tuple[dict, dict, dict, dict]:
    """``"solver=cg,DecompositionConfig.threshold=0.1"`` -> (LiftProtocol overrides ``{"solver": "cg"}``,
    DecompositionConfig overrides ``{"threshold": 0.1}``, MuJoCo-Warp constants ``{}``, validate() arguments ``{}``);
    ``"base"`` -> empty dicts; ``mjw.H_ONE_TILE_MAX=52`` sets that :data:`MJW_CONSTANTS` entry while the variant's model
    is built and run, ``mjw.block_dim.linesearch_iterative=64`` that field of the built models' ``block_dim``;
    ``validate.skip_penetrating=True`` passes that argument to :func:`bimanwarp.validate.validate` (the grasps that fail
    the penetration check not simulated: the same verdicts, no motion reported for them)."""
    from bimanwarp.config import DecompositionConfig, LiftProtocol, parse_overrides

    mjw, vkw, rest = {}, {}, []
    for item in ([] if text.strip() == "base" else text.split(",")):
        if item.strip().startswith("validate."):
            k, _, v = item.strip()[len("validate."):].partition("=")
            if k not in VALIDATE_ARGS or v.strip() not in ("True", "False"):
                raise SystemExit(f"--variant: validate.NAME=True|False with NAME one of {', '.join(VALIDATE_ARGS)}, got {item!r}")
            vkw[k] = v.strip() == "True"
        elif item.strip().startswith("mjw."):
            k, _, v = item.strip()[4:].partition("=")
            if not v.strip().isdigit() or not (k in MJW_CONSTANTS or (k.startswith(BLOCK_DIM_PREFIX) and k[len(BLOCK_DIM_PREFIX):] in _block_dims())):
                raise SystemExit(f"--variant: mjw.NAME=INT with NAME one of {', '.join(MJW_CONSTANTS)} or {BLOCK_DIM_PREFIX}FIELD "
                                 f"(a MuJoCo-Warp BlockDim field), got {item!r}")
            mjw[k] = int(v)
        else:
            rest.append(item)
    try:
        return (*parse_overrides(",".join(rest) or "base", LiftProtocol, DecompositionConfig), mjw, vkw)
    except ValueError as e:
        raise SystemExit(f"--variant: {e}") from None


def kernel_profile(lift, n: int) -> dict[str, float]:
    """ms per control step of each kernel over n control steps, CUDA graph off (top 25)."""
    from bimanwarp.device import kernel_times

    wp.synchronize_device(lift.device)
    with lift.hessian_tiling():  # LiftProtocol.hessian, as LiftTest.run steps
        if lift.native_substeps:  # the protocol's time step into MuJoCo-Warp's Data (a screen's pass left its own there)
            lift._push_state(lift.lift)
        times = kernel_times(lambda: [lift._simulate_control_step(lift.lift) for _ in range(n)], n)
    return {"total": sum(times.values()), **dict(list(times.items())[:25])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: cuda if present)")
    ap.add_argument("--batch", default=None, help="comma-separated grasp counts (default: 1000,8000 on CUDA, 2 on CPU)")
    ap.add_argument("--grasps", default=None, help="GraspSet .npz to tile (its own object is validated; no USD needed)")
    ap.add_argument("--synth-batch", type=int, default=None, help="grasps synthesized when --grasps is absent (default 64 CUDA, 2 CPU)")
    ap.add_argument("--synth-steps", type=int, default=None, help="MALA steps for them (default 2000 CUDA, 300 CPU)")
    ap.add_argument("--substeps", type=int, default=None, help="override LiftProtocol.substeps")
    ap.add_argument("--protocol", choices=("paper", "strict"), default="paper", help="validation protocol (default: paper)")
    ap.add_argument("--subset", type=int, default=None, metavar="N",
                    help="with --grasps: N of its grasps drawn at random (numpy default_rng(0).choice, sorted) instead of all of them")
    ap.add_argument("--steps", type=int, default=None, help="control steps (default: the protocol's 120)")
    ap.add_argument("--close-fingers", type=float, default=None, help="override LiftProtocol.close_fingers (rad)")
    ap.add_argument("--variant", action="append", default=None, metavar="KEY=VALUE[,KEY=VALUE]",
                    help="LiftProtocol / DecompositionConfig overrides to time in turn ('base' = none); repeatable")
    ap.add_argument("--chunk", type=int, default=None, metavar="N",
                    help="one model of N grasps (6N worlds), reused over the batch in chunks of N (default: the whole batch in one); "
                         "grasps_per_s_incl_build then tells what one build over several chunks gives")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="CUDA: per-kernel ms per control step over N steps")
    args = ap.parse_args(argv)
    if args.chunk is not None and args.chunk < 1:
        raise SystemExit(f"--chunk must be >= 1, got {args.chunk}")

    from bimanwarp.device import graph_memory, quiet_warp, release_graph_memory, resolve_device

    quiet_warp()
    wp.init()
    device = resolve_device(args.device)
    cuda = wp.get_device(device).is_cuda
    batches = [int(b) for b in (args.batch or ("1000,8000" if cuda else "2")).split(",")]

    from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION
    from bimanwarp.grasps import GraspSet
    from bimanwarp.hand import HandPair
    from bimanwarp.objects import ObjectModel
    from bimanwarp.validate import LiftTest, PenetrationChecker, convex_decomposition, validate

    hands = HandPair(device=device)
    gs = GraspSet.load_npz(args.grasps) if args.grasps else None
    if gs is not None:  # the grasp file's own object (already repaired and centred)
        obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                          gs.object_scale, np.zeros(3), [], source=args.grasps)
    else:
        from bimanwarp.assets import demo_scene_path
        from bimanwarp.usd import load_scene_objects

        obj = load_scene_objects(demo_scene_path())[0]
    cfg = STRICT_VALIDATION if args.protocol == "strict" else DEFAULT_VALIDATION
    lift_kw = {k: v for k, v in (("substeps", args.substeps), ("close_fingers", args.close_fingers)) if v is not None}
    if lift_kw:
        cfg = replace(cfg, lift=replace(cfg.lift, **lift_kw))
    if args.steps is not None:
        cfg = replace(cfg, lift=replace(cfg.lift, duration=args.steps / cfg.lift.control_hz))

    t0 = time.perf_counter()
    if gs is not None:
        base = gs.pose
        if args.subset is not None:
            if not 1 <= args.subset <= len(base):
                raise SystemExit(f"--subset must be in [1, {len(base)}], got {args.subset}")
            base = base[np.sort(np.random.default_rng(0).choice(len(base), args.subset, replace=False))]
    else:
        from bimanwarp.optimize import synthesize

        sb = args.synth_batch or (64 if cuda else 2)
        ss = args.synth_steps if args.synth_steps is not None else (2000 if cuda else 300)
        base = synthesize(obj, sb, steps=ss, seed=0, device=device, hands=hands).pose
    synth_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    parts = convex_decomposition(obj, cfg.decomposition)
    decomp_s = time.perf_counter() - t0

    variants = [parse_variant(v) for v in (args.variant or ["base"])]
    import mujoco_warp._src.types as mjw_types  # the MJW_CONSTANTS a variant sets
    pieces = {(): parts}  # convex decomposition per DecompositionConfig override (CoACD runs once each)
    results, first = [], {}
    for B in batches:
        pose = np.resize(base, (B, base.shape[1])).astype(np.float32)
        for vi, (over, dover, mjw, vkw) in enumerate(variants):
            consts, block_dims = split_mjw(mjw)
            saved = {k: getattr(mjw_types, k) for k in consts}
            for k, v in consts.items():
                setattr(mjw_types, k, v)
            lift = lt = early = None  # (a failed variant's models go here, before the next one's are built)
            try:
                vcfg = replace(cfg, lift=replace(cfg.lift, **over)) if over else cfg
                if dover:
                    vcfg = replace(vcfg, decomposition=replace(vcfg.decomposition, **dover))
                key = tuple(sorted(dover.items()))
                if key not in pieces:
                    t0 = time.perf_counter()
                    pieces[key] = convex_decomposition(obj, vcfg.decomposition)
                    print(json.dumps({"decomposition": dover, "convex_parts": len(pieces[key]), "s": time.perf_counter() - t0}), file=sys.stderr, flush=True)
                # an earlier variant's graphs gone (their graph memory, apart from Warp's pool, trimmed): each variant builds on
                # the memory the first had (2026-12-24: 32 of 70 GiB were left to the variants after the first at 8k)
                release_graph_memory(device)
                free_before = wp.get_device(device).free_memory / 2**30 if cuda else None
                t0 = time.perf_counter()
                lift = LiftTest(obj, hands, min(B, args.chunk or B), vcfg, device=device, parts=pieces[key])
                screen = lift.lift.screen_substeps  # as it runs here (screen_substeps "auto": 5 on CUDA for 1,000 grasps or more, else off)
                if screen:  # the screen's companion model is part of the build, as the main one is
                    lift.companion()
                for lt in (lift, lift._companion):  # block dims: on the built models, before any graph is captured
                    for k, v in block_dims.items():
                        if lt is not None:
                            setattr(lt.solver.mjw_model.block_dim, k, v)
                build_s = time.perf_counter() - t0
                free_gib = wp.get_device(device).free_memory / 2**30 if cuda else None  # the device's free memory with this variant's models built
                t0 = time.perf_counter()
                # loads/compiles every kernel and captures the CUDA graph (the screen's: at its substeps, then the companion's)
                lift.run(pose[: lift.n_grasps], steps=2, substeps=screen or None)
                if screen:
                    lift.companion().run(pose[: lift.companion().n_grasps], steps=2)
                warm_s = time.perf_counter() - t0
                checker = PenetrationChecker(obj, hands, vcfg.penetration)
                checker(pose[: min(B, 8)])
                early = [lt._early for lt in (lift, lift._companion) if lt is not None and lt._early is not None]
                for e in early:  # LiftProtocol.early_convergence: the Hessian rebuilds skipped, counted from here
                    e.skipped.zero_()
                t0 = time.perf_counter()
                res = validate(obj, pose, hands, vcfg, lift_test=lift, **vkw)
                wp.synchronize_device(device)
                total_s = time.perf_counter() - t0
                sim_s = res.meta["sim_seconds"]
                world_steps = B * lift.n_trials * vcfg.lift.steps * vcfg.lift.substeps  # over all chunks
                niter = lift.solver.mjw_data.solver_niter.numpy()
                graph_bytes = graph_memory(device)  # the captured graphs' own allocations (None on the CPU)
                rec = {
                    "batch": B, "chunk": lift.n_grasps, "variant": over, "screen_substeps": screen, "decomposition": dover, "convex_parts": len(pieces[key]), "worlds": lift.n_worlds, "grasps_per_s": B / total_s, "grasps_per_s_sim_only": B / sim_s,
                    "grasps_per_s_incl_build": B / (total_s + build_s),
                    "world_steps_per_s": world_steps / sim_s, "validate_s": total_s, "sim_s": sim_s, "build_s": build_s,
                    "warmup_s": warm_s, "gpu_free_gib_before_build": free_before, "gpu_free_gib_after_build": free_gib,
                    # after the run: the device's free memory, and what the captured graphs hold of it (their allocations)
                    "gpu_free_gib_after_run": wp.get_device(device).free_memory / 2**30 if cuda else None,
                    "gpu_graph_mem_gib": None if graph_bytes is None else graph_bytes / 2**30, "success_rate": res.success_rate, "held_rate": float(np.mean(res.held)),
                    "failures": res.summary()["failures"], "capacity_rebuilds": res.meta.get("capacity_rebuilds", 0), "capacity_reruns": res.meta.get("capacity_reruns", 0),
                    "solver_limit_trials": res.meta.get("solver_limit_trials", 0),
                    # the solver's load at the end of the run (its last substep): what the collision pipeline handed it
                    "contacts_per_world_end": float(lift.solver.mjw_data.nacon.numpy()[0]) / lift.n_worlds,
                    "constraint_rows_per_world_end": float(np.mean(lift.solver.mjw_data.nefc.numpy())),
                    # the Newton solver's iterations in the last substep: per world (mean) and the batch's loop (max)
                    "solver_iterations_end": [float(np.mean(niter)), int(niter.max())],
                }
                if early:  # Newton iterations whose Hessian rebuild was skipped, per world-substep of the protocol (at most 1)
                    rec["hessian_rebuilds_skipped_per_world_substep"] = sum(int(e.skipped.numpy()[0]) for e in early) / world_steps
                if screen:  # trials re-run at the protocol's substeps, of all B x 6, and the companion's worlds
                    # and the seconds of sim_s the re-runs took (the rest: the first pass at screen_substeps)
                    rec.update(screen_reruns=res.meta["screen_reruns"], screen_rerun_fraction=res.meta["screen_reruns"] / (B * lift.n_trials),
                               companion_worlds=lift.companion().n_worlds, screen_rerun_s=res.meta["screen_rerun_seconds"])
                    # LiftProtocol.screen_early_step / overlap_companion: the companion passes run beside another run, and
                    # the trials re-run from the early start (of them, those the screen flagged at the end)
                    rec.update({k: res.meta[k] for k in ("screen_side_by_side", "screen_early_reruns", "screen_early_flagged") if k in res.meta})
                if vi == 0:
                    first[B] = res
                else:
                    rec["agree_success"] = float(np.mean(res.success == first[B].success))
                    rec["agree_trials"] = float(np.mean(res.trial_held == first[B].trial_held))
                    # the direction of any disagreement: trials held here only (a looser variant) / in the first only
                    rec["trials_held_only_here"] = int(np.sum(res.trial_held & ~first[B].trial_held))
                    rec["trials_held_only_first"] = int(np.sum(~res.trial_held & first[B].trial_held))
                if args.profile > 0 and cuda:
                    rec["kernel_ms_per_control_step"] = kernel_profile(lift, args.profile)
                results.append(rec)
                # the Hessian's padded width: 64 = MuJoCo-Warp's blocked Cholesky, 52 = one tile (LiftProtocol.hessian)
                rec["nv_pad"] = int(lift.solver.mjw_model.nv_pad)
                if vkw:  # validate()'s arguments (validate.NAME=...): with skip_penetrating, meta's count of grasps not simulated
                    rec.update(validate_args=vkw, not_simulated=res.meta.get("not_simulated", 0))
                if mjw:
                    rec["mujoco_warp_constants"] = mjw
                    if block_dims:  # as the models ran them (the screen's companion after the lift test's)
                        rec["block_dim"] = {k: [getattr(lt.solver.mjw_model.block_dim, k) for lt in (lift, lift._companion) if lt is not None] for k in block_dims}
                print(json.dumps(rec, default=str), file=sys.stderr, flush=True)  # survives a time limit on a larger batch
                del lift, lt, early, res, checker  # every reference to this variant's models (the companion's too) and graphs
            except Exception as e:  # one failing variant (e.g. a setting a new MuJoCo-Warp refuses) costs only its own line
                if vi == 0:
                    raise  # the first variant is what the others are compared with
                rec = {"batch": B, "variant": over, "decomposition": dover, "error": f"{type(e).__name__}: {e}"}
                results.append(rec)
                print(json.dumps(rec, default=str), file=sys.stderr, flush=True)
            finally:
                for k, v in saved.items():
                    setattr(mjw_types, k, v)

    dev = wp.get_device(device)
    print(json.dumps({
        "benchmark": "bench_validate", "device": device, "device_name": dev.name if cuda else platform.processor() or platform.machine(),
        "warp": wp.config.version, "object": obj.name, "object_mass_kg": cfg.lift.density * obj.volume, "convex_parts": len(parts),
        "grasps_source": args.grasps or f"synthesized {len(base)} x {args.synth_steps if args.synth_steps is not None else (2000 if cuda else 300)} steps, tiled",
        "synth_s": synth_s, "decomposition_s": decomp_s, "protocol": asdict(cfg.lift), "results": results,
    }, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
