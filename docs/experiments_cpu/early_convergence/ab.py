import sys, time
from dataclasses import replace
import numpy as np
from bimanwarp.device import quiet_warp
quiet_warp()
from bimanwarp.config import DEFAULT_VALIDATION as cfg
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest
gs = GraspSet.load_npz(sys.argv[1]); n = int(sys.argv[2]); steps = int(sys.argv[3]); reps = int(sys.argv[4])
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale, np.zeros(3), [], source=sys.argv[1])
hands = HandPair(device="cpu")
lts = {e: LiftTest(obj, hands, n, replace(cfg, lift=replace(cfg.lift, early_convergence=e)), device="cpu") for e in (False, True)}
for lt in lts.values():
    lt.run(gs.pose[:n], steps=1)
res, times = {}, {False: [], True: []}
for rep in range(reps):
    for e, lt in lts.items():
        if lt._early is not None: lt._early.skipped.zero_()
        t0 = time.perf_counter(); r = lt.run(gs.pose[:n], steps=steps); times[e].append(time.perf_counter() - t0)
        res[e] = r
        sk = int(lt._early.skipped.numpy()[0]) if lt._early is not None else None
        print(e, rep, round(times[e][-1], 2), "s; skipped", sk, "of", lt.n_worlds * steps * cfg.lift.substeps, "world-substeps", flush=True)
print("identical final_q", np.array_equal(res[False]["final_q"], res[True]["final_q"]), "min times", min(times[False]), min(times[True]))
