"""Table of the noslip runs on the 48 demo grasps: per-grasp held trials (-x +x -y +y -z +z) of each variant -> demo48.csv,
counts, agreement and creep -> summary.json. Each variant's verdicts come from ../contacts/verdicts.py, e.g.

    python docs/experiments_cpu/contacts/verdicts.py demo_grasps.npz noslip_iterations=10 noslip10.npz

    python docs/experiments_cpu/noslip/summarize.py docs/experiments_cpu/noslip base=base.npz noslip3=noslip3.npz ...
"""
import csv
import json
import sys

import numpy as np

out, runs = sys.argv[1], dict(a.split("=", 1) for a in sys.argv[2:])
z = {k: np.load(v) for k, v in runs.items()}
names = list(z)
with open(f"{out}/demo48.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["grasp"] + [f"{k}: held trials (-x +x -y +y -z +z)" for k in names])
    for i in range(len(z[names[0]]["held"])):
        w.writerow([i] + ["".join(str(int(x)) for x in z[k]["trial_held"][i]) for k in names])
ref = z[names[0]]
summary = {k: {"held": int(v["held"].sum()), "success": int(v["success"].sum()), "sim_s": float(v["sim_seconds"]),
               "median_largest_trial_displacement_of_held_mm": float(np.median(v["displacement"][v["held"]].max(1)) * 1e3),
               f"held_agree_with_{names[0]}": int((v["held"] == ref["held"]).sum()),
               f"held_here_not_in_{names[0]}": int((v["held"] & ~ref["held"]).sum()),
               f"held_in_{names[0]}_not_here": int((ref["held"] & ~v["held"]).sum())} for k, v in z.items()}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=1)
print(json.dumps(summary, indent=1))
