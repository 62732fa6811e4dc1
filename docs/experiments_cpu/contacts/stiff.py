"""verdicts with every geom's solref timeconst set to TC (stiffer contacts): does MuJoCo-Warp's and Newton's disagreement shrink?"""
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
src, spec, tc, out = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale, np.zeros(3), [], source=src)
over, _ = parse_overrides(spec, LiftProtocol, DecompositionConfig) if spec != "base" else ({}, {})
cfg = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, **over))
hands = HandPair(device="cpu")
lt = LiftTest(obj, hands, len(gs.pose), cfg, device="cpu")
sr = lt.solver.mjw_model.geom_solref
a = sr.numpy(); print('solref before', a.reshape(-1, 2)[0]); a[..., 0] = tc; sr.assign(a)
t0 = time.perf_counter()
r = validate(obj, gs.pose, hands, cfg, lift_test=lt)
np.savez(out, held=r.held, success=r.success, displacement=r.displacement, trial_held=r.displacement < cfg.lift.threshold)
print(json.dumps({"spec": spec, "tc": tc, "held": int(r.held.sum()), "success": int(r.success.sum()), "s": time.perf_counter() - t0}))
