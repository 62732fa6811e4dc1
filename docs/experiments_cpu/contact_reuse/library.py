"""One MuJoCo-Warp collision pass per control step against a pass every substep, on library objects (Warp CPU).

For each object of SOURCE (default library:4 at 0.2 m, the paper's table size): N grasps synthesized with the defaults,
then the paper protocol's lift test with both collision settings; writes OUT.json (per object: verdicts and trials the
same, held counts, CPU seconds) and the displacements.

    python docs/experiments_cpu/contact_reuse/library.py library:4 8 out_prefix [first last]
"""

import json
import sys
import time
from dataclasses import replace

import numpy as np

from bimanwarp.config import DEFAULT_VALIDATION as cfg
from bimanwarp.hand import HandPair
from bimanwarp.library import list_objects
from bimanwarp.optimize import synthesize
from bimanwarp.validate import LiftTest, _run_with_capacity

src, n, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
entries = list_objects(src, diameter=0.2)
lo, hi = (int(sys.argv[4]), int(sys.argv[5])) if len(sys.argv) > 5 else (0, len(entries))
hands = HandPair(device="cpu")
res = {}
for e in entries[lo:hi]:
    obj = e.load()
    t0 = time.perf_counter()
    pose = synthesize(obj, n, seed=0, device="cpu", hands=hands).pose
    rec = {"synth_s": time.perf_counter() - t0}
    disp = {}
    for name, k in (("every_substep", 1), ("per_control_step", 0)):
        c = replace(cfg, lift=replace(cfg.lift, collide_every=k))
        t0 = time.perf_counter()
        r, _, _ = _run_with_capacity(LiftTest(obj, hands, n, c, device="cpu"), pose, None)
        rec[f"{name}_s"] = time.perf_counter() - t0
        disp[name] = r["displacement"]
    a, b = (disp[k] < cfg.lift.threshold for k in ("every_substep", "per_control_step"))
    rec.update(held=[int(a.all(1).sum()), int(b.all(1).sum())], grasps=n, verdicts_same=int((a.all(1) == b.all(1)).sum()),
               trials_same=int((a == b).sum()), trials=int(a.size),
               max_disp_mm={k: np.round(v.max(1) * 1e3, 2).tolist() for k, v in disp.items()})
    res[e.name] = rec
    print(e.name, json.dumps(rec), flush=True)
json.dump(res, open(out + ".json", "w"), indent=1)
