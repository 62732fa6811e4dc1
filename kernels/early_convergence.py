"""The Newton solver's convergence test before its Hessian rebuild (``LiftProtocol.early_convergence``).

MuJoCo-Warp's Newton iteration ends with the gradient, a rebuild and factorization of the Hessian
H = M + J^T D J, the Newton step H^-1 g and only then the convergence test (``solver._solve_done``): a world
is done when the line search's step is zero, its improvement or its gradient norm is below the tolerance, or
the Newton decrement's model improvement 0.5 g^T H^-1 g is. On the lift test's held grasps most worlds
converge in their first iteration, so the rebuild after it is work thrown away. This kernel tests the same
criteria first, with g^T M^-1 g in place of g^T H^-1 g: the constraint term J^T D J of H is positive
semi-definite, so H >= M, g^T H^-1 g <= g^T M^-1 g, and a world whose bound is below the tolerance is one
that ``_solve_done`` would mark done. Such a world is marked done here (the iteration counted, as there) and
MuJoCo-Warp's rebuild skips it; every other world goes on as before. The same iterations, the same motion.
"""

import warp as wp


@wp.func
def m_inv_norm2(grad: wp.array2d(dtype=float), m_inv_grad: wp.array2d(dtype=float), world: int, nv: int) -> float:
    """g^T M^-1 g of one world: its gradient against M^-1 g (twice the bound on the Newton decrement's improvement)."""
    gmg = float(0.0)
    for i in range(nv):
        gmg += grad[world, i] * m_inv_grad[world, i]
    return gmg


@wp.kernel
def mark_converged(
    tolerance: wp.array(dtype=float),
    inertia_scale: wp.array(dtype=float),
    grad: wp.array2d(dtype=float),
    grad_dot: wp.array(dtype=float),
    m_inv_grad: wp.array2d(dtype=float),
    improvement: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
    nv: int,
    bound_margin: float,
    done: wp.array(dtype=bool),
    solver_niter: wp.array(dtype=int),
    nsolving: wp.array(dtype=int),
    skipped: wp.array(dtype=int),
):
    """``_solve_done``'s test with g^T M^-1 g for the Newton decrement: a world it passes is done, its iteration
    counted and ``nsolving`` decremented there as ``_solve_done`` does; ``skipped[0]`` counts them. ``grad`` /
    ``grad_dot``: MuJoCo-Warp's own (its gradient kernels, launched just before: the very values ``_solve_done`` would
    read). The bound must stay below ``bound_margin`` x the tolerance: where H is close to M (no active row), the two
    factorizations round differently, and a margin keeps a world at the tolerance's edge to MuJoCo-Warp's own test."""
    world = wp.tid()
    if done[world]:
        return
    gmg = m_inv_norm2(grad, m_inv_grad, world, nv)
    tol = tolerance[world % tolerance.shape[0]]
    scale = inertia_scale[world]
    gain = scale * improvement[world]
    gradient = scale * wp.sqrt(grad_dot[world])
    converged = (alpha[world] == 0.0) or (gain > 0.0 and gain < tol) or (gradient < tol) or (scale * 0.5 * gmg < bound_margin * tol)
    if converged:
        solver_niter[world] += 1
        done[world] = True
        wp.atomic_add(nsolving, 0, -1)
        wp.atomic_add(skipped, 0, 1)
