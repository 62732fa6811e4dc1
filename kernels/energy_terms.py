"""The seven grasp-energy terms (paper Sec. III-B), accumulated per grasp into terms[b, t].

Columns of ``terms`` (see :data:`bimanwarp.grasps.ENERGY_TERMS`): 0 fc, 1 dis, 2 objpen,
3 selfpen, 4 bimpen, 5 joint, 6 vew. Every kernel is differentiable under ``wp.Tape``
(accumulation by atomics, no loop-carried values), so the gradient reaches the pose.
"""

import warp as wp

from .geometry import geom_sdf_world
from .sdf import SdfGrid, mesh_signed_distance, sdf_bounds

FC = wp.constant(0)
DIS = wp.constant(1)
OBJPEN = wp.constant(2)
SELFPEN = wp.constant(3)
BIMPEN = wp.constant(4)
JOINT = wp.constant(5)
VEW = wp.constant(6)
N_TERMS = 7


@wp.kernel
def contact_sums(
    mesh: wp.uint64,
    grid: SdfGrid,
    candidates: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    contacts: wp.array2d(dtype=int),
    n_per_hand: int,
    j0: int,
    max_dist: float,
    preload: float,
    terms: wp.array2d(dtype=float),
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
    first: wp.array(dtype=wp.vec3),
    second: wp.array(dtype=wp.mat33),
):
    """Per contact j of grasp b: E_dis += |d_j + preload|; sums of c_j, x_j x c_j, x_j, |x_j|^2 I - x_j x_j^T.

    A candidate is a sphere (centre p, radius r; r = 0: a point): d_j = SDF(p) - r is its gap to
    the surface, x_j = p - r n(p) its point nearest the surface, and c_j = -n(p) the inward object
    normal there (the paper's contact normal). E_dis measures |d_j + preload|: the contacts aim
    ``preload`` metres into the object (0: at the surface). Thread j handles contact ``j0 + j``
    (``j0 = n_per_hand * h`` for one hand h alone).
    """
    b, jt = wp.tid()
    j = jt + j0
    h = j // n_per_hand
    k = contacts[b, j]
    p = candidates[b, h, k]
    r = radius[k]
    sd, n, c = mesh_signed_distance(mesh, grid, p, max_dist)
    d = sd - r
    x = p - r * n
    wp.atomic_add(terms, b, DIS, wp.abs(d + preload))
    cn = -n
    wp.atomic_add(force, b, cn)
    wp.atomic_add(torque, b, wp.cross(x, cn))
    wp.atomic_add(first, b, x)
    wp.atomic_add(second, b, wp.dot(x, x) * wp.identity(n=3, dtype=float) - wp.outer(x, x))


@wp.kernel
def grasp_matrix_terms(
    n_contacts: int,
    det_floor: float,
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
    first: wp.array(dtype=wp.vec3),
    second: wp.array(dtype=wp.mat33),
    terms: wp.array2d(dtype=float),
):
    """E_fc = ||G c|| and E_vew = det(G G^T)^(-1/2) with G = [I ... I; [x_1]x ... [x_n]x].

    G c = (sum c_j, sum x_j x c_j). G G^T = [[n I, B], [B^T, D]] has
    det = n^3 det(D - B^T B / n) = n^3 det(sum_j |y_j|^2 I - y_j y_j^T), y_j = x_j - mean(x).
    """
    b = wp.tid()
    f = force[b]
    t = torque[b]
    terms[b, FC] = wp.sqrt(wp.dot(f, f) + wp.dot(t, t) + 1.0e-12)
    nf = float(n_contacts)
    m = first[b] / nf
    J = second[b] - nf * (wp.dot(m, m) * wp.identity(n=3, dtype=float) - wp.outer(m, m))
    det = nf * nf * nf * wp.max(wp.determinant(J), det_floor)
    terms[b, VEW] = 1.0 / wp.sqrt(det)


@wp.kernel
def hand_points_in_object(
    mesh: wp.uint64,
    grid: SdfGrid,
    points: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    max_dist: float,
    allow: float,
    h0: int,
    terms: wp.array2d(dtype=float),
):
    """E_objpen (hand -> object): depth r - SDF(p) of the hands' collision spheres (capsule axis
    points with the capsule radius, box surface points with radius 0) inside the object, beyond
    ``allow`` metres. Hand index = h0 + thread h (h0 = 0 with 2 threads: both hands; h0 = k with
    1 thread: hand k)."""
    b, ht, i = wp.tid()
    h = ht + h0
    p = points[b, h, i]
    r = radius[i] - allow
    if sdf_bounds(grid, p)[0] < r:  # else certainly clear: no query at all
        d, n, c = mesh_signed_distance(mesh, grid, p, max_dist)
        if d < r:
            wp.atomic_add(terms, b, OBJPEN, r - d)


@wp.func
def depth_in_hand(
    p: wp.vec3,
    r: float,
    b: int,
    h: int,
    cull_inv: wp.array3d(dtype=wp.transform),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
) -> float:
    """Sum over hand h's capsules/boxes of how deep the sphere (p, r) lies inside each.

    ``cull_inv`` is a copy of ``geom_inv`` without gradient: testing on it first means the
    differentiable read -- and its adjoint atomic, contended by every point of the grasp on
    the GPU -- only happens for primitives that p actually penetrates.
    """
    depth = float(0.0)
    for g in range(geom_type.shape[0]):
        if geom_sdf_world(cull_inv[b, h, g], geom_type[g], geom_size[g], p) < r:
            depth += wp.max(r - geom_sdf_world(geom_inv[b, h, g], geom_type[g], geom_size[g], p), 0.0)
    return depth


@wp.kernel
def object_points_in_hand(
    points: wp.array(dtype=wp.vec3),
    root_ng: wp.array3d(dtype=wp.transform),
    cull_inv: wp.array3d(dtype=wp.transform),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    reach: float,
    allow: float,
    h0: int,
    terms: wp.array2d(dtype=float),
):
    """E_objpen (object -> hand): depth of object surface points inside the hands' capsules/boxes,
    beyond ``allow`` metres.

    ``root_ng``: link transforms without gradient (for the reach test only). Hand = h0 + thread h.
    """
    b, ht, o = wp.tid()
    h = ht + h0
    p = points[o]
    if wp.length(p - wp.transform_get_translation(root_ng[b, h, 0])) < reach:
        depth = depth_in_hand(p, -allow, b, h, cull_inv, geom_inv, geom_type, geom_size)
        if depth > 0.0:
            wp.atomic_add(terms, b, OBJPEN, depth)


@wp.kernel
def keypoint_self_penetration(
    keypoints: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    cull_inv: wp.array3d(dtype=wp.transform),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    mask: wp.array2d(dtype=int),
    h0: int,
    terms: wp.array2d(dtype=float),
):
    """E_selfpen: overlap of each keypoint sphere with the non-adjacent links of its own hand (h0 + thread h).

    Tested first on ``cull_inv`` (``geom_inv`` without gradient, as in ``depth_in_hand``) so that
    the differentiable read and its contended adjoint atomic only happen for overlapping pairs."""
    b, ht, k = wp.tid()
    h = ht + h0
    p = keypoints[b, h, k]
    r = radius[k]
    for g in range(geom_type.shape[0]):
        if mask[k, g] != 0:
            if geom_sdf_world(cull_inv[b, h, g], geom_type[g], geom_size[g], p) < r:
                sd = geom_sdf_world(geom_inv[b, h, g], geom_type[g], geom_size[g], p)
                wp.atomic_add(terms, b, SELFPEN, wp.max(r - sd, 0.0))


@wp.kernel
def hand_points_in_other_hand(
    points: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    root_ng: wp.array3d(dtype=wp.transform),
    cull_inv: wp.array3d(dtype=wp.transform),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    reach: float,
    terms: wp.array2d(dtype=float),
):
    """E_bimpen, both directions: depth of hand h's collision spheres inside the other hand's primitives."""
    b, h, i = wp.tid()
    o = 1 - h
    p = points[b, h, i]
    if wp.length(p - wp.transform_get_translation(root_ng[b, o, 0])) < reach + radius[i]:
        depth = depth_in_hand(p, radius[i], b, o, cull_inv, geom_inv, geom_type, geom_size)
        if depth > 0.0:
            wp.atomic_add(terms, b, BIMPEN, depth)


@wp.kernel
def joint_limits(
    pose: wp.array2d(dtype=float),
    pose_stride: int,
    lower: wp.array(dtype=float),
    upper: wp.array(dtype=float),
    h0: int,
    terms: wp.array2d(dtype=float),
):
    """E_joint: sum over the hands' joints (hand h0 + thread h) of the distance outside [lower, upper]."""
    b, ht, j = wp.tid()
    h = ht + h0
    q = pose[b, h * pose_stride + 9 + j]
    wp.atomic_add(terms, b, JOINT, wp.max(q - upper[j], 0.0) + wp.max(lower[j] - q, 0.0))


@wp.kernel
def weighted_total(terms: wp.array2d(dtype=float), weights: wp.array(dtype=float), total: wp.array(dtype=float)):
    b = wp.tid()
    total[b] = (
        weights[0] * terms[b, 0] + weights[1] * terms[b, 1] + weights[2] * terms[b, 2] + weights[3] * terms[b, 3]
        + weights[4] * terms[b, 4] + weights[5] * terms[b, 5] + weights[6] * terms[b, 6]
    )
