import numpy as np, warp as wp, trimesh
from dataclasses import replace
from bimanwarp.device import quiet_warp
quiet_warp(); wp.init()
from bimanwarp.config import DEFAULT_VALIDATION as CFG
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest, convex_decomposition
gs = GraspSet.load_npz('/tmp/w4/demo.npz')
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale, np.zeros(3), [], source='x')
hp = HandPair(device='cpu')
parts = convex_decomposition(obj)
import os
tol = float(os.environ.get('MERGE', '0'))
if tol > 0:
    new = []
    for v, f in parts:
        q = np.round(v / tol)
        _, keep = np.unique(q, axis=0, return_index=True)
        h = trimesh.Trimesh(v[np.sort(keep)]).convex_hull
        new.append((np.asarray(h.vertices), np.asarray(h.faces)))
    print('verts', [len(v) for v, f in parts][:3], '->', [len(v) for v, f in new][:3])
    parts = new
import sys, os
for spec in [eval(a) for a in sys.argv[1:]]:
    c = replace(CFG, lift=replace(CFG.lift, **spec))
    lt = LiftTest(obj, hp, 1, c, device='cpu', parts=parts)
    lt.run(gs.pose[[0]], steps=0)
    if os.environ.get('NOGRAPH'):
        print('graphadr', lt.solver.mjw_model.mesh_graphadr.numpy()[:4]); lt.solver.mjw_model.mesh_graphadr.fill_(-1)
    # one substep by hand to fill contacts at the initial pose
    lt._simulate_control_step() if False else None
    lt.solver.step(lt.state_0, lt.state_1, lt.control, lt.contacts, 1e-6) if lt.pipeline is None else (lt.pipeline.collide(lt.state_0, lt.contacts), lt.solver.step(lt.state_0, lt.state_1, lt.control, lt.contacts, 1e-6))
    d, mm = lt.solver.mjw_data, lt.solver.mjw_model
    n = d.nacon.numpy()[0]
    w = d.contact.worldid.numpy()[:n]; dist = d.contact.dist.numpy()[:n]; geom = d.contact.geom.numpy()[:n]
    gx = d.geom_xpos.numpy(); gm = d.geom_xmat.numpy(); gsz = mm.geom_size.numpy(); gt = mm.geom_type.numpy()
    print(spec)
    for g1, g2 in sorted(set(map(tuple, geom[w == 5].tolist()))):
        if g2 < 36 or gt[g1] != 3:  # capsule (mjGEOM_CAPSULE = 3) vs object piece
            continue
        piece = trimesh.Trimesh(*parts[g2 - 36]).convex_hull
        p, R = gx[5, g1], gm[5, g1].reshape(3, 3)
        r, h = gsz[0 if gsz.ndim == 2 else 5, g1][:2] if gsz.ndim == 2 else gsz[5, g1][:2]
        seg = p[None] + np.linspace(-h, h, 2001)[:, None] * R[:, 2][None]
        _, dd, _ = trimesh.proximity.closest_point(piece, seg)
        inside = piece.contains(seg)
        sd = np.where(inside, -dd, dd)
        true = sd.min() - r
        k = (w == 5) & (geom[:, 0] == g1) & (geom[:, 1] == g2)
        print('  ', (g1, g2), 'true depth mm', round(true * 1000, 3), 'reported', np.round(dist[k] * 1000, 3))
