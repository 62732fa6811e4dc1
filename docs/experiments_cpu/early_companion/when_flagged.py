"""When does a trial the screen flags first show it? The screen's pass (LiftProtocol.screen_substeps) with every
grasp recorded: the object's displacement after every control step, against the trials flagged at the end
(moved more than screen_margin x threshold, penetrating grasps excluded as validate does).

    python docs/experiments_cpu/early_companion/when_flagged.py GRASPS.npz LO HI SUBSTEPS OUT.npz
"""
import sys
import time

import numpy as np

from bimanwarp.config import DEFAULT_VALIDATION
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest, PenetrationChecker

src, lo, hi, sub, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
cfg = DEFAULT_VALIDATION
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                  gs.object_scale, np.zeros(3), [], source=src)
hands = HandPair(device="cpu")
pose = gs.pose[lo:hi]
ok_pen = ~PenetrationChecker(obj, hands, cfg.penetration)(pose).penetrating(cfg.penetration)
lt = LiftTest(obj, hands, len(pose), cfg, device="cpu")
t0 = time.perf_counter()
r = lt.run(pose, substeps=sub, record=np.arange(len(pose)))
traj = r["trajectory"]  # (steps + 1, B, 6, bodies, 7)
p = traj[:, :, :, lt.object_body, :3]
moved = np.linalg.norm(p - p[:1], axis=-1)  # (steps + 1, B, 6): the object's displacement after each control step (m)
np.savez(out, moved=moved, displacement=r["displacement"], ok_pen=ok_pen, substeps=sub, seconds=time.perf_counter() - t0)
print(out, "seconds %.1f" % (time.perf_counter() - t0), "end vs run displacement max diff", float(np.nanmax(np.abs(moved[-1] - r["displacement"]))))
