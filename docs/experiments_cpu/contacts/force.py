import numpy as np, warp as wp, sys
from dataclasses import replace
from bimanwarp.device import quiet_warp
quiet_warp(); wp.init()
sys.path.insert(0, '/work/main')
from tests.conftest import palms_on_box, BOX
import trimesh
from bimanwarp.objects import make_object
from bimanwarp.config import DEFAULT_VALIDATION as CFG
from bimanwarp.hand import HandPair
from bimanwarp.validate import LiftTest
hp = HandPair(device='cpu')
m = trimesh.creation.box(BOX); box = make_object(m.vertices, m.faces, name='box')
g = palms_on_box(hp, -0.001)
for spec in [dict(), dict(contacts='newton')]:
    c = replace(CFG, lift=replace(CFG.lift, **spec))
    lt = LiftTest(box, hp, 1, c, device='cpu')
    lt.run(g, steps=6)
    d = lt.solver.mjw_data
    n = d.nacon.numpy()[0]
    w = d.contact.worldid.numpy()[:n]; adr = d.contact.efc_address.numpy()[:n]; geom = d.contact.geom.numpy()[:n]
    ef = d.efc.force.numpy()
    k = np.where(w == 4)[0]
    tot = {}
    for i in k:
        a = adr[i, 0]
        f = ef[4, a] if ef.ndim == 2 else ef[a]
        tot[tuple(geom[i])] = tot.get(tuple(geom[i]), 0) + f
    print(spec, 'normal force per geom pair (N), world 4 (-z gravity):', {kk: round(float(v), 1) for kk, v in tot.items()}, 'sum', round(float(sum(tot.values())), 1))
