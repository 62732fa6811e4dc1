"""CPU against GPU, strict protocol: 48 of the 1,024 `--oversample 4` demo grasps validated on the H200 on
2026-12-24 (docs/experiments_gpu/2026-12-24_h200/, the .npz carries the GPU's strict verdicts), drawn with
numpy default_rng(0), validated again on Warp CPU with the same (default) strict protocol -- or at SUBSTEPS physics
substeps (the time-step check of the GPU's verdicts); prints one JSON line.
usage: python strict_q4_subset.py GRASPS.npz [N [SUBSTEPS]]"""
import json
import sys
import time

from dataclasses import replace

import numpy as np

from bimanwarp.config import STRICT_VALIDATION
from bimanwarp.device import quiet_warp
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import trials_held, validate

quiet_warp()
path, n = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 48
cfg = STRICT_VALIDATION
if len(sys.argv) > 3:
    cfg = replace(cfg, lift=replace(cfg.lift, substeps=int(sys.argv[3])))
gs = GraspSet.load_npz(path)
z = np.load(path, allow_pickle=True)
assert set(np.unique(z["valid_substeps"])) == {16}, "expected the 16-substep GPU verdicts"
idx = np.sort(np.random.default_rng(0).choice(len(gs.pose), n, replace=False))
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                  gs.object_scale, np.zeros(3), [], source=path)
t0 = time.perf_counter()
res = validate(obj, gs.pose[idx], HandPair(device="cpu"), cfg, device="cpu")
gpu_ok, gpu_disp = z["valid_success"][idx].astype(bool), z["valid_displacement"][idx]
held_both = res.held & z["valid_held"][idx].astype(bool)
print(json.dumps({
    "grasps": n, "substeps": cfg.lift.substeps, "indices": idx.tolist(), "cpu_success": int(res.success.sum()), "gpu_success": int(gpu_ok.sum()),
    "agree_success": int((res.success == gpu_ok).sum()),
    "agree_trials": int((res.trial_held == trials_held(gpu_disp, z["valid_rotation"][idx], res.threshold, res.rotation_threshold)).sum()),
    "cpu_only": idx[res.success & ~gpu_ok].tolist(), "gpu_only": idx[~res.success & gpu_ok].tolist(),
    "median_abs_disp_diff_m_held_both": float(np.median(np.abs(res.displacement - gpu_disp)[held_both])) if held_both.any() else None,
    "max_abs_disp_diff_m_held_both": float(np.max(np.abs(res.displacement - gpu_disp)[held_both])) if held_both.any() else None,
    "cpu_s": time.perf_counter() - t0,
}))
