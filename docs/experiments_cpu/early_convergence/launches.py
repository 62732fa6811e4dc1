"""Kernel launches of one control step (16 substeps) with early_convergence off and on, and of MuJoCo-Warp's M solves.

    python docs/experiments_cpu/early_convergence/launches.py .devstage/run/demo_grasps.npz
"""
import sys
from dataclasses import replace
import numpy as np
import warp as wp
from bimanwarp.device import quiet_warp
quiet_warp()
from bimanwarp.config import DEFAULT_VALIDATION as cfg
from bimanwarp.grasps import GraspSet
from bimanwarp.hand import HandPair
from bimanwarp.objects import ObjectModel
from bimanwarp.validate import LiftTest
gs = GraspSet.load_npz(sys.argv[1])
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale, np.zeros(3), [], source=sys.argv[1])
hands = HandPair(device="cpu")
for e in (False, True):
    lt = LiftTest(obj, hands, 2, replace(cfg, lift=replace(cfg.lift, early_convergence=e)), device="cpu")
    lt.run(gs.pose[:2], steps=2)
    n = {"launch": 0, "tiled": 0}
    L, LT = wp.launch, wp.launch_tiled
    def cl(*a, **k):
        n["launch"] += 1; return L(*a, **k)
    def ct(*a, **k):
        n["tiled"] += 1; return LT(*a, **k)
    wp.launch, wp.launch_tiled = cl, ct
    try:
        with lt.hessian_tiling():
            lt._simulate_control_step(lt.lift)
    finally:
        wp.launch, wp.launch_tiled = L, LT
    print("early_convergence", e, n, "per substep", {k: v / lt.lift.substeps for k, v in n.items()})
import mujoco_warp._src.smooth as SM
d, m = lt.solver.mjw_data, lt.solver.mjw_model
ec = lt._early
for name, fn in (("factor_solve_i", lambda: SM.factor_solve_i(m, d, d.M, ec.m_factor, ec.m_diag_inv, ec.m_inv_grad, ec.last_grad, store_factor=False)),
                 ("factor_solve_i store", lambda: SM.factor_solve_i(m, d, d.M, ec.m_factor, ec.m_diag_inv, ec.m_inv_grad, ec.last_grad, store_factor=True)),
                 ("solve_LD", lambda: SM.solve_LD(m, d, ec.m_factor, ec.m_diag_inv, ec.m_inv_grad, ec.last_grad))):
    n = {"launch": 0, "tiled": 0}
    L, LT = wp.launch, wp.launch_tiled
    def cl(*a, **k):
        n["launch"] += 1; return L(*a, **k)
    def ct(*a, **k):
        n["tiled"] += 1; return LT(*a, **k)
    wp.launch, wp.launch_tiled = cl, ct
    try:
        fn()
    finally:
        wp.launch, wp.launch_tiled = L, LT
    print(name, n, "M_tiles", m.M_tiles, "qLD_block_total", m.qLD_block_total, d.qLD.shape)
