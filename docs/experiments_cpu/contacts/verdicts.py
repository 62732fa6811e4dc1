"""Per-grasp verdicts of one LiftProtocol variant on a GraspSet file -> npz (held per trial, displacement, success, seconds)."""
import sys, time, json
from dataclasses import replace
import numpy as np
import warp as wp
from bimanwarp.device import quiet_warp
quiet_warp(); wp.init()
from bimanwarp.config import DEFAULT_VALIDATION, LiftProtocol, DecompositionConfig, parse_overrides
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import validate, LiftTest
src, spec, out = sys.argv[1], sys.argv[2], sys.argv[3]
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale, np.zeros(3), [], source=src)
over, _ = parse_overrides(spec, LiftProtocol, DecompositionConfig) if spec != "base" else ({}, {})
cfg = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, **over))
hands = HandPair(device="cpu")
t0 = time.perf_counter()
r = validate(obj, gs.pose, hands, cfg, device="cpu")
s = time.perf_counter() - t0
np.savez(out, held=r.held, success=r.success, displacement=r.displacement, trial_held=r.displacement < cfg.lift.threshold, seconds=s, sim_seconds=r.meta["sim_seconds"])
print(json.dumps({"spec": spec, "n": len(r.success), "success": float(r.success.mean()), "held": float(r.held.mean()), "s": s, "sim_s": r.meta["sim_seconds"]}))
