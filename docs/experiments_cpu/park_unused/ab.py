"""park_unused on against off: a lift test run whose trial mask fills only part of the worlds (as the screen's companion
and a partly filled chunk do), Warp CPU.

    python docs/experiments_cpu/park_unused/ab.py GRASPS.npz N USED STEPS REPS

A LiftTest of N grasps (6N worlds) of the npz; each run simulates the first USED (grasp, trial) pairs of its first grasps
for STEPS control steps, REPS times per setting, alternating. Prints the seconds of each run, the used worlds' results
bit for bit against each other, and the constraint rows and contacts per world at the end.
"""
import sys
import time
from dataclasses import replace

import numpy as np

from bimanwarp.device import quiet_warp

quiet_warp()
from bimanwarp.config import DEFAULT_VALIDATION as cfg  # noqa: E402
from bimanwarp.grasps import GraspSet  # noqa: E402
from bimanwarp.hand import HandPair  # noqa: E402
from bimanwarp.objects import ObjectModel  # noqa: E402
from bimanwarp.validate import LiftTest  # noqa: E402

gs = GraspSet.load_npz(sys.argv[1])
n, used, steps, reps = (int(x) for x in sys.argv[2:6])
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale,
                  np.zeros(3), [], source=sys.argv[1])
hands = HandPair(device="cpu")
pose = gs.pose[:n]
mask = np.zeros((n, 6), bool)
mask.ravel()[:used] = True
lts = {p: LiftTest(obj, hands, n, replace(cfg, lift=replace(cfg.lift, park_unused=p)), device="cpu") for p in (False, True)}
for lt in lts.values():
    lt.run(pose, steps=1, trials=mask)
times, res = {False: [], True: []}, {}
for rep in range(reps):
    for p, lt in lts.items():
        t0 = time.perf_counter()
        res[p] = lt.run(pose, steps=steps, trials=mask)
        times[p].append(time.perf_counter() - t0)
        d = lt.solver.mjw_data
        print(f"park_unused={p} rep {rep}: {times[p][-1]:.2f} s; rows per world at the end {np.mean(d.nefc.numpy()):.1f}, "
              f"contacts {int(d.nacon.numpy()[0]) / lt.n_worlds:.1f}", flush=True)
same = all(np.array_equal(res[False][k], res[True][k], equal_nan=True) for k in ("final_q", "displacement", "rotation"))
print(f"worlds {lts[True].n_worlds}, used {used}: min {min(times[False]):.2f} s (copies) against {min(times[True]):.2f} s (parked), "
      f"{min(times[False]) / min(times[True]):.2f}x; used worlds bit for bit: {same}")
