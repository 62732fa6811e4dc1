"""validate() of grasps [lo, hi) of a GraspSet with LiftProtocol overrides (JSON), saved for compare.py.

    python docs/experiments_cpu/screen/agree.py GRASPS.npz LO HI paper|strict '{"screen_substeps": 8}' OUT.npz
"""
import json
import sys
import time
from dataclasses import replace

import numpy as np

from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import validate

src, lo, hi, proto, over, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], json.loads(sys.argv[5]), sys.argv[6]
cfg = STRICT_VALIDATION if proto == "strict" else DEFAULT_VALIDATION
cfg = replace(cfg, lift=replace(cfg.lift, **over))
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                  gs.object_scale, np.zeros(3), [], source=src)
t0 = time.perf_counter()
r = validate(obj, gs.pose[lo:hi], HandPair(device="cpu"), cfg, device="cpu")
wall = time.perf_counter() - t0
np.savez(out, displacement=r.displacement, rotation=r.rotation, success=r.success, trial_held=r.trial_held,
         penetration_ok=~r.penetration.penetrating(cfg.penetration), sim_s=r.meta["sim_seconds"], wall_s=wall,
         screen_reruns=r.meta.get("screen_reruns", -1))
print(over, proto, r, "| sim %.1f s, wall %.1f s, re-run trials %s" % (r.meta["sim_seconds"], wall, r.meta.get("screen_reruns")))
