"""Object displacement (mm) after 20 control steps of two demo grasps (6 trials each), implicitfast against MuJoCo 4.1's discrete
integrator, at 4-64 substeps (Warp CPU). Run: python docs/experiments_cpu/integrator/discrete.py"""
import numpy as np, time
from dataclasses import replace
from bimanwarp.config import DEFAULT_VALIDATION
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest
gs = GraspSet.load_npz('.devstage/run/demo_grasps.npz')
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale, np.zeros(3), [], source='x')
hp = HandPair(device="cpu")
for integ, sub in (("implicitfast", 16), ("implicitfast", 32), ("implicitfast", 64), ("discrete", 4), ("discrete", 8), ("discrete", 16), ("discrete", 32)):
    cfg = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, integrator=integ, substeps=sub))
    lt = LiftTest(obj, hp, 2, cfg, device="cpu")
    lt.run(gs.pose[1:3], steps=1)
    t = time.perf_counter(); r = lt.run(gs.pose[1:3], steps=20); dt = time.perf_counter() - t
    print(integ, sub, "%.1f s" % dt, np.round(r["displacement"] * 1e3, 2))
