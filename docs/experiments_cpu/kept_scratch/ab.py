"""kept_scratch on against off, the full paper protocol (validate) on the first N grasps of an npz, Warp CPU.

    python docs/experiments_cpu/kept_scratch/ab.py GRASPS.npz N [strict]

Prints per setting the validation's seconds and whether every per-grasp array is bit for bit the same.
"""
import sys
import time
from dataclasses import replace

import numpy as np

from bimanwarp.device import quiet_warp

quiet_warp()
from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION  # noqa: E402
from bimanwarp.grasps import GraspSet  # noqa: E402
from bimanwarp.hand import HandPair  # noqa: E402
from bimanwarp.objects import ObjectModel  # noqa: E402
from bimanwarp.validate import validate  # noqa: E402

gs = GraspSet.load_npz(sys.argv[1])
n = int(sys.argv[2])
base = STRICT_VALIDATION if len(sys.argv) > 3 and sys.argv[3] == "strict" else DEFAULT_VALIDATION
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale,
                  np.zeros(3), [], source=sys.argv[1])
hands = HandPair(device="cpu")
out = {}
for kept in (True, False):
    cfg = replace(base, lift=replace(base.lift, kept_scratch=kept))
    t0 = time.perf_counter()
    out[kept] = validate(obj, gs.pose[:n], hands, cfg, device="cpu")
    print(f"kept_scratch={kept}: {time.perf_counter() - t0:.1f} s, success {out[kept].success.sum()} / {n}", flush=True)
a, b = out[True], out[False]
same = {k: bool(np.array_equal(getattr(a, k), getattr(b, k))) for k in ("success", "held", "displacement", "rotation", "reason")}
print("bit for bit:", same)
