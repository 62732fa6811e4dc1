"""Could the screen skip the re-run of a trial that fails by far (the object dropped) at the screen's substeps?

    python docs/experiments_cpu/screen/decisive.py SCREEN.npz REF.npz [threshold_m]

SCREEN: agree.py at the screen's substeps and no screen ('{"substeps": 8}'): what the screen's first pass sees.
REF: every trial at the protocol's 16 (../contact_reuse/*_per_control_step.npz). For X = 1, 2, 3, 5, 10: the trials
that moved at least X thresholds at the screen's substeps, and how many of those hold at 16 (a skip would turn them
into failures); the grasps that pass the penetration check only.
"""
import sys

import numpy as np

s, r = np.load(sys.argv[1]), np.load(sys.argv[2])
thr = float(sys.argv[3]) if len(sys.argv) > 3 else 0.02
ok = s["penetration_ok"]
d_s = s["displacement"][ok]
d_r = r["displacement"] if len(r["displacement"]) == ok.sum() else r["displacement"][ok]
flag = d_s >= 0.5 * thr  # what the screen re-runs (margin 0.5)
print(f"{sys.argv[1]}: {ok.sum()} grasps, {flag.sum()} trials re-run by the screen, {(d_r >= thr).sum()} trials fail at the reference")
for x in (1, 2, 3, 5, 10):
    far = d_s >= x * thr
    print(f"  moved >= {x:>2} x threshold at the screen: {far.sum():>3} trials, {int((far & (d_r < thr)).sum())} of them held at the reference")
