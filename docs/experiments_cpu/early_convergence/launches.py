"""Kernel launches of one control step (16 substeps) with early_convergence off and on, and of MuJoCo-Warp's M solves.

    python docs/experiments_cpu/early_convergence/launches.py .devstage/run/demo_grasps.npz
"""
import sys
from dataclasses import replace

import numpy as np
import warp as wp

from bimanwarp.device import quiet_warp

quiet_warp()
import mujoco_warp._src.smooth as SM  # noqa: E402

from bimanwarp.config import DEFAULT_VALIDATION as cfg  # noqa: E402
from bimanwarp.grasps import GraspSet  # noqa: E402
from bimanwarp.hand import HandPair  # noqa: E402
from bimanwarp.objects import ObjectModel  # noqa: E402
from bimanwarp.validate import LiftTest  # noqa: E402


def launches(fn) -> dict:
    """wp.launch / wp.launch_tiled calls made by fn() (MuJoCo-Warp looks both up on the warp module at every call)."""
    n = {"launch": 0, "tiled": 0}
    launch, tiled = wp.launch, wp.launch_tiled

    def count(key, f):
        def counted(*a, **k):
            n[key] += 1
            return f(*a, **k)
        return counted

    wp.launch, wp.launch_tiled = count("launch", launch), count("tiled", tiled)
    try:
        fn()
    finally:
        wp.launch, wp.launch_tiled = launch, tiled
    return n


gs = GraspSet.load_npz(sys.argv[1])
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale,
                  np.zeros(3), [], source=sys.argv[1])
hands = HandPair(device="cpu")
for e in (False, True):
    lt = LiftTest(obj, hands, 2, replace(cfg, lift=replace(cfg.lift, early_convergence=e)), device="cpu")
    lt.run(gs.pose[:2], steps=2)

    def step():
        with lt.hessian_tiling():
            lt._simulate_control_step(lt.lift)

    n = launches(step)
    print("early_convergence", e, n, "per substep", {k: v / lt.lift.substeps for k, v in n.items()})
d, m, ec = lt.solver.mjw_data, lt.solver.mjw_model, lt._early
print("M's blocks (size, count):", [(t.size, t.adr.size) for t in m.M_tiles])
for name, fn in (("factor_solve_i", lambda: SM.factor_solve_i(m, d, d.M, ec.m_factor, ec.m_diag_inv, ec.m_inv_grad, ec.last_grad, store_factor=False)),
                 ("solve_LD", lambda: SM.solve_LD(m, d, ec.m_factor, ec.m_diag_inv, ec.m_inv_grad, ec.last_grad))):
    print(name, launches(fn))
