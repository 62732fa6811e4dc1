"""Does noslip let the lift test run fewer physics substeps? 10 noslip sweeps at 4 / 6 / 16 substeps on the 48 demo grasps
(.devstage/run/demo_grasps.npz, tools/device_stage.sh), against 16; 8 substeps from ../demo48.csv (noslip10, the same grasps).
Each run:  python docs/experiments_cpu/contacts/verdicts.py demo_grasps.npz noslip_iterations=10,substeps=4 ns10_s4.npz
Then:      python docs/experiments_cpu/noslip/substeps/summarize.py ns10_s4.npz ns10_s6.npz ns10_s16.npz  -> trials.csv, summary.json
"""
import csv
import json
import sys
from pathlib import Path

import numpy as np

here = Path(__file__).parent
rows = list(csv.reader(open(here.parent / "demo48.csv")))
col = [i for i, h in enumerate(rows[0]) if h.startswith("noslip10:")][0]
runs = {int(Path(p).stem.split("_s")[-1]): np.load(p) for p in sys.argv[1:]}
trials = {k: v["trial_held"] for k, v in runs.items()}
trials[8] = np.array([[c == "1" for c in r[col]] for r in rows[1:]])
subs = sorted(trials)
ref = trials[16]
with open(here / "trials.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["grasp"] + [f"substeps {k}: held trials (-x +x -y +y -z +z)" for k in subs])
    for i in range(len(ref)):
        w.writerow([i] + ["".join(str(int(x)) for x in trials[k][i]) for k in subs])
prev = json.load(open(here.parent / "summary.json"))["noslip10"]  # 8 substeps: the noslip run of ../
summary = {}
for k in subs:
    h, rh = trials[k].all(1), ref.all(1)
    summary[f"substeps_{k}"] = {
        "held": int(h.sum()), "success": int(runs[k]["success"].sum()) if k in runs else prev["success"],
        "held_verdicts_agree_with_16": int((h == rh).sum()), "trials_agree_with_16": int((trials[k] == ref).sum()),
        "held_here_not_at_16": int((h & ~rh).sum()), "held_at_16_not_here": int((rh & ~h).sum()),
        "cpu_sim_s": float(runs[k]["sim_seconds"]) if k in runs else prev["sim_s"]}
json.dump(summary, open(here / "summary.json", "w"), indent=1)
print(json.dumps(summary, indent=1))
