import sys, numpy as np
a = np.load(sys.argv[1]); thr = float(sys.argv[3]) if len(sys.argv) > 3 else 0.02
for f in sys.argv[2].split(","):
    b = np.load(f)
    ta = a['displacement'] < thr; tb = b['displacement'] < thr
    if len(sys.argv) > 4:  # strict: rotation < 15 deg too
        ta &= a['rotation'] < np.deg2rad(15); tb &= b['rotation'] < np.deg2rad(15)
    ha, hb = ta.all(1), tb.all(1)
    both = ta & tb
    d = np.abs(a['displacement'] - b['displacement'])[both] * 1e3
    print(f.split('/')[-1], "held %d vs %d of %d; verdicts agree %d, trials %d of %d; held-trial |dd| median %.4f max %.3f mm; sim %.0f vs %.0f s" % (
        ha.sum(), hb.sum(), len(ha), (ha == hb).sum(), (ta == tb).sum(), ta.size, np.median(d), d.max(), a['sim_s'], b['sim_s']))
    for i in np.where(ha != hb)[0]:
        print("   flip", i, np.round(a['displacement'][i] * 1e3, 1), np.round(b['displacement'][i] * 1e3, 1))
