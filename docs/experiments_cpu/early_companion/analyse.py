"""How early the screen's flagged trials show: for each control step K, of the trials flagged at the end (moved >
screen_margin x threshold at the screen's substeps; penetrating grasps excluded), the share already past d at K, and
the trials past d at K that end up not flagged (extra re-runs).

    python docs/experiments_cpu/early_companion/analyse.py demo48_s6.npz q4_48_s6.npz
"""
import sys

import numpy as np

from bimanwarp.config import DEFAULT_VALIDATION

lift = DEFAULT_VALIDATION.lift
flag_at = 0.5 * lift.threshold  # the default screen_margin 0.5
for f in sys.argv[1:]:
    z = np.load(f)
    moved, ok = z["moved"], z["ok_pen"]
    mask = np.broadcast_to(ok[:, None], moved.shape[1:])
    flagged = (moved[-1] > flag_at) & mask
    print(f"{f}: {int(flagged.sum())} flagged of {int(mask.sum())} trials (penetration-check passing grasps)")
    for d in (0.002, 0.005, 0.01):
        row = []
        for K in (10, 20, 30, 45, 60, 90):
            early = (moved[K] > d) & mask
            row.append(f"K={K}: {int((early & flagged).sum())}/{int(flagged.sum())} +{int((early & ~flagged).sum())}")
        print(f"  past {d * 1000:.0f} mm at step K:  " + "  ".join(row))
    late = flagged & ~((moved[30] > 0.002) & mask)
    if late.any():
        b, t = np.nonzero(late)
        print("  flagged but within 2 mm at step 30:", [(int(i), int(j), round(float(moved[30, i, j]) * 1000, 2), round(float(moved[-1, i, j]) * 1000, 1)) for i, j in zip(b, t)])
    # the early start as validate makes it: the most moved trials at step K, as many as the companion has worlds (its
    # grasps: ceil(screen_capacity x the grasps), six worlds each), each moved more than LiftProtocol.screen_early_move
    # (flagged caught / unflagged taken too: re-runs for nothing, their results the screen's)
    for cap in (0.09, 0.12, 0.15):
        n = int(np.ceil(moved.shape[1] * cap)) * moved.shape[2]
        row = []
        for K in (40, 60, 70, 80, 90, 100):
            score = np.where(mask, moved[K], -1.0).ravel()
            early = np.zeros(score.shape, bool)
            early[np.argsort(-score, kind="stable")[:n]] = True
            early = (early & (score > lift.screen_early_move)).reshape(flagged.shape)
            row.append(f"K={K}: {int((early & flagged).sum())}/{int(flagged.sum())} +{int((early & ~flagged).sum())}")
        print(f"  most moved at step K, companion {cap} x the grasps ({n} worlds):  " + "  ".join(row))
