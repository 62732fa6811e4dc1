"""Screened runs (agree.py) against a reference run of every trial at the protocol's substeps.

    python docs/experiments_cpu/screen/compare.py REF.npz A.npz[,B.npz] [threshold_m [strict]]

REF: an agree.py file, or one of ../contact_reuse/*.npz (LiftTest.run output: displacement, rotation, sim_s).
Trials are compared on the grasps that pass the penetration check (the screen never re-runs the others: their
verdict is "penetration" whatever the lift test says).
"""
import sys

import numpy as np

a = np.load(sys.argv[1])
thr = float(sys.argv[3]) if len(sys.argv) > 3 else 0.02
strict = len(sys.argv) > 4


def held(z):
    t = z["displacement"] < thr
    if strict:  # strict: turn < 15 deg too
        t &= z["rotation"] < np.deg2rad(15)
    return t


for f in sys.argv[2].split(","):
    b = np.load(f)
    ok = b["penetration_ok"]
    ta, tb = held(a)[ok], held(b)[ok]
    ha, hb = ta.all(1), tb.all(1)
    print(f.split("/")[-1], "of %d grasps passing the penetration check: held %d vs %d; verdicts agree %d; trials %d of %d; "
          "re-run trials %d of %d (%.1f %%); sim %.0f vs %.0f s" % (
              ok.sum(), ha.sum(), hb.sum(), (ha == hb).sum(), (ta == tb).sum(), ta.size,
              b["screen_reruns"], b["displacement"].size, 100 * b["screen_reruns"] / b["displacement"].size, a["sim_s"], b["sim_s"]))
    for i in np.where(ha != hb)[0]:
        print("   flip", np.flatnonzero(ok)[i], np.round(a["displacement"][ok][i] * 1e3, 1), np.round(b["displacement"][ok][i] * 1e3, 1))
