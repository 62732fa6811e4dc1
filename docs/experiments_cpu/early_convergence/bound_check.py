"""Is g^T M^-1 g an upper bound of MuJoCo-Warp's Newton decrement g^T H^-1 g in the lift test? (LiftProtocol.early_convergence)

    python docs/experiments_cpu/early_convergence/bound_check.py GRASPS.npz N STEPS

Runs the first N grasps of a GraspSet file for STEPS control steps with early_convergence on; after every Hessian
rebuild that the test before it did not skip, compares MuJoCo-Warp's Newton decrement (ctx.newton_decrement) with the
bound of the same world (the test's g and M^-1 g, this substep's M) and prints the largest ratio (< 1: a bound) and
the number of worlds above 1.
"""
import sys

import numpy as np
import warp as wp

from bimanwarp.device import quiet_warp

quiet_warp()
import mujoco_warp._src.solver as mjs  # noqa: E402

from bimanwarp.config import DEFAULT_VALIDATION as cfg  # noqa: E402
from bimanwarp.grasps import GraspSet  # noqa: E402
from bimanwarp.hand import HandPair  # noqa: E402
from bimanwarp.kernels.early_convergence import m_inv_norm2  # noqa: E402
from bimanwarp.objects import ObjectModel  # noqa: E402
from bimanwarp.validate import LiftTest  # noqa: E402


@wp.kernel
def ratio(done: wp.array(dtype=bool), nd: wp.array(dtype=float), g: wp.array2d(dtype=float), mg: wp.array2d(dtype=float), nv: int,
          worst: wp.array(dtype=float), above: wp.array(dtype=int), compared: wp.array(dtype=int)):
    w = wp.tid()
    if done[w]:
        return
    b = m_inv_norm2(g, mg, w, nv)
    if b > 0.0:
        r = nd[w] / b
        wp.atomic_max(worst, 0, r)
        wp.atomic_add(compared, 0, 1)
        if r > 1.0:
            wp.atomic_add(above, 0, 1)


src, n, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
gs = GraspSet.load_npz(src)
obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction, gs.object_scale,
                  np.zeros(3), [], source=src)
lt = LiftTest(obj, HandPair(device="cpu"), n, cfg, device="cpu")
ec = lt._early
worst, above, compared = wp.zeros(1, dtype=float, device="cpu"), wp.zeros(1, dtype=int, device="cpu"), wp.zeros(1, dtype=int, device="cpu")
hooked = mjs._update_gradient


def update_gradient(m, d, ctx, compact=False, grad=True):
    inside = ec.nsolving is not None
    out = hooked(m, d, ctx, compact=compact, grad=grad)
    if inside:  # after a rebuild in an iteration: the worlds the test left to MuJoCo-Warp
        wp.launch(ratio, dim=d.nworld, inputs=[ctx.done, ctx.newton_decrement, ec.last_grad, ec.m_inv_grad, m.nv], outputs=[worst, above, compared], device="cpu")
    return out


mjs._update_gradient = update_gradient
try:
    lt.run(gs.pose[:n], steps=steps)
finally:
    mjs._update_gradient = hooked
print(f"{n} grasps x {steps} control steps: rebuilds skipped {int(ec.skipped.numpy()[0])}; rebuilds compared {int(compared.numpy()[0])}, "
      f"largest g'H^-1 g / g'M^-1 g {float(worst.numpy()[0]):.4f}, above 1: {int(above.numpy()[0])}")
