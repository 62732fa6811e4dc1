"""validate() of grasps [lo, hi) of a GraspSet at the defaults with MuJoCo-Warp's one-tile Hessian limit raised
(``mujoco_warp._src.types.H_ONE_TILE_MAX``, 48 as shipped; the lift test's nv is 50), saved as ../screen/agree.py does.

    python docs/experiments_cpu/one_tile/agree_one_tile.py GRASPS.npz LO HI H_ONE_TILE_MAX OUT.npz
"""
import sys
import time

import numpy as np
import mujoco_warp._src.types as mjw_types

from bimanwarp.config import DEFAULT_VALIDATION as cfg
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import validate

src, lo, hi, tile, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
mjw_types.H_ONE_TILE_MAX = tile
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                  gs.object_scale, np.zeros(3), [], source=src)
t0 = time.perf_counter()
r = validate(obj, gs.pose[lo:hi], HandPair(device="cpu"), cfg, device="cpu")
wall = time.perf_counter() - t0
np.savez(out, displacement=r.displacement, rotation=r.rotation, success=r.success, trial_held=r.trial_held,
         penetration_ok=~r.penetration.penetrating(cfg.penetration), sim_s=r.meta["sim_seconds"], wall_s=wall, screen_reruns=0)
print("H_ONE_TILE_MAX", tile, r, "| sim %.1f s, wall %.1f s" % (r.meta["sim_seconds"], wall))
