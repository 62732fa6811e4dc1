"""When does a failing lift trial cross the 2 cm threshold? (an early-exit lever for the lift test, #4)

Simulates every grasp of a GraspSet file under the paper protocol on the Warp CPU, recording the
object pose after every control step (LiftTest.run(record=...)), and writes summary.json: the
first control step at which each failed grasp's object is 2 cm from its start in any trial,
the share of world-steps that stopping a grasp's six worlds there would save, and the creep of
the held grasps (their largest final displacement). Run from the repository root:

    python docs/experiments_cpu/early_exit/first_crossing.py demo_grasps.npz docs/experiments_cpu/early_exit/summary.json
"""

import json
import sys
import time

import numpy as np

from bimanwarp.config import DEFAULT_VALIDATION as cfg
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest, _run_with_capacity

src, out = sys.argv[1], sys.argv[2]
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                  gs.object_scale, np.zeros(3), [], source=src)
B, S, thr = len(gs.pose), cfg.lift.steps, cfg.lift.threshold
lift = LiftTest(obj, HandPair(device="cpu"), B, cfg, device="cpu")
t0 = time.perf_counter()
r, lift, _ = _run_with_capacity(lift, gs.pose, None, record=list(range(B)))
sim_s = time.perf_counter() - t0
ob = r["trajectory"][:, :, :, -1, :3]  # (S + 1, B, 6, 3): the object is the last body of a world
d = np.linalg.norm(ob - ob[:1], axis=-1)  # displacement after every control step
assert np.allclose(d[-1], r["displacement"]), "recorded and returned displacements differ"
over = d >= thr
held = ~over[-1].any(1)
first = np.where(over.any(0), over.argmax(0), S + 1).min(1)  # per grasp: first step any trial is past 2 cm
work = np.minimum(first, S).sum() / (S * B)  # share of world-steps still needed with the early exit
res = {
    "grasps": B, "held": int(held.sum()), "control_steps": S, "threshold_m": thr, "sim_s": sim_s,
    "failed_first_crossing_step": sorted(first[~held].tolist()),
    "crossed_then_back_below": int((over.any(0) & ~over[-1]).sum()),
    "world_steps_needed_with_early_exit": float(work), "speedup_bound": float(1 / work),
    "failing_trials_per_direction": dict(zip(("-x", "+x", "-y", "+y", "-z", "+z"), (over[-1]).sum(0).tolist())),
    "held_max_final_displacement_mm": np.round(np.sort(d[-1][held].max(1)) * 1e3, 2).tolist(),
    "failed_max_final_displacement_mm": np.round(np.sort(d[-1][~held].max(1)) * 1e3, 1).tolist(),
    "median_max_displacement_mm_at_step": {int(s): {"held": float(np.median(d[s][held].max(1)) * 1e3),
                                                    "failed": float(np.median(d[s][~held].max(1)) * 1e3)} for s in (15, 30, 60, 90, 120)},
}
json.dump(res, open(out, "w"), indent=1)
print(json.dumps(res))
