import sys, time, json, numpy as np
from dataclasses import replace
from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest, _run_with_capacity
src, lo, hi, proto, over, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], json.loads(sys.argv[5]), sys.argv[6]
cfg = STRICT_VALIDATION if proto == "strict" else DEFAULT_VALIDATION
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                  gs.object_scale, np.zeros(3), [], source=src)
c = replace(cfg, lift=replace(cfg.lift, **over))
pose = gs.pose[lo:hi]
lift = LiftTest(obj, HandPair(device="cpu"), len(pose), c, device="cpu")
t0 = time.perf_counter()
targets = None
if c.lift.close_fingers > 0:
    from bimanwarp.validate import PenetrationChecker, closed_targets
    targets = closed_targets(PenetrationChecker(obj, HandPair(device="cpu"), c.penetration), pose, c.lift)
r, lift, _ = _run_with_capacity(lift, pose, targets)
sim = time.perf_counter() - t0
np.savez(out, displacement=r["displacement"], rotation=r["rotation"], final_q=r["final_q"], sim_s=sim)
print(over, proto, "sim s %.1f" % sim)
