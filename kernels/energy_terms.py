"""The seven grasp-energy terms (paper Sec. III-B), accumulated per grasp into terms[b, t].

Columns of ``terms`` (see :data:`bimanwarp.grasps.ENERGY_TERMS`): 0 fc, 1 dis, 2 objpen,
3 selfpen, 4 bimpen, 5 joint, 6 vew. Every kernel is differentiable under ``wp.Tape``
(accumulation by atomics, no loop-carried values), so the gradient reaches the pose.
"""

import warp as wp

from .geometry import geom_sdf_world
from .sdf import SdfGrid, face_signed_distance, mesh_closest_face, sdf_bounds

FC = wp.constant(0)
DIS = wp.constant(1)
OBJPEN = wp.constant(2)
SELFPEN = wp.constant(3)
BIMPEN = wp.constant(4)
JOINT = wp.constant(5)
VEW = wp.constant(6)
N_TERMS = 7


@wp.kernel
def contact_closest(
    mesh: wp.uint64,
    grid: SdfGrid,
    candidates: wp.array3d(dtype=wp.vec3),
    contacts: wp.array2d(dtype=int),
    n_per_hand: int,
    j0: int,
    max_dist: float,
    face_out: wp.array2d(dtype=int),
    uvs_out: wp.array2d(dtype=wp.vec3),
):
    """Query pass of :func:`contact_sums` (off the tape): the closest object face of each chosen
    contact (thread j: contact ``j0 + j``), -1 where none lies within ``max_dist``."""
    b, jt = wp.tid()
    j = jt + j0
    f, u, v, sign = mesh_closest_face(mesh, grid, candidates[b, j // n_per_hand, contacts[b, j]], max_dist)
    face_out[b, j] = f
    uvs_out[b, j] = wp.vec3(u, v, sign)


@wp.kernel
def contact_sums(
    mesh: wp.uint64,
    candidates: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    contacts: wp.array2d(dtype=int),
    n_per_hand: int,
    j0: int,
    max_dist: float,
    preload: float,
    face_in: wp.array2d(dtype=int),
    uvs_in: wp.array2d(dtype=wp.vec3),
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
    (``j0 = n_per_hand * h`` for one hand h alone), at the face :func:`contact_closest` found.
    """
    b, jt = wp.tid()
    j = jt + j0
    h = j // n_per_hand
    k = contacts[b, j]
    p = candidates[b, h, k]
    r = radius[k]
    f = face_in[b, j]
    sd = max_dist
    n = wp.vec3(0.0, 0.0, 1.0)
    if f >= 0:
        w = uvs_in[b, j]
        sd, n, c = face_signed_distance(mesh, f, w[0], w[1], w[2], p)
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


# Penetration terms come in two launches each. A culling pass, off the tape, finds what a point
# penetrates: the closest face for points inside the object, a bit mask of the primitives for
# points inside a hand. The differentiable pass then recomputes only those depths, cheaply (no
# BVH query, no loop over primitives a point misses). Under wp.Tape the backward kernel replays
# its forward: with the search in it, replay and adjoint cost ~3.5x the forward pass itself.


@wp.kernel
def hand_points_closest(
    mesh: wp.uint64,
    grid: SdfGrid,
    points: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    max_dist: float,
    allow: float,
    h0: int,
    face_out: wp.array3d(dtype=int),
    uvs_out: wp.array3d(dtype=wp.vec3),
):
    """Culling pass of E_objpen (hand -> object): for each collision sphere of hand h0 + thread h,
    the closest object face if the sphere reaches deeper than ``allow`` into the object, else -1."""
    b, ht, i = wp.tid()
    h = ht + h0
    p = points[b, h, i]
    r = radius[i] - allow
    face = int(-1)
    if sdf_bounds(grid, p)[0] < r:  # else certainly clear: no query at all
        f, u, v, sign = mesh_closest_face(mesh, grid, p, max_dist)
        if f >= 0:
            d, n, c = face_signed_distance(mesh, f, u, v, sign, p)
            if d < r:
                face = f
                uvs_out[b, h, i] = wp.vec3(u, v, sign)
    face_out[b, h, i] = face


@wp.kernel
def hand_points_in_object(
    mesh: wp.uint64,
    points: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    allow: float,
    h0: int,
    face_in: wp.array3d(dtype=int),
    uvs_in: wp.array3d(dtype=wp.vec3),
    terms: wp.array2d(dtype=float),
):
    """E_objpen (hand -> object): depth r - SDF(p) of the hands' collision spheres (capsule axis
    points with the capsule radius, box surface points with radius 0) inside the object, beyond
    ``allow`` metres, at the faces :func:`hand_points_closest` found. Hand index = h0 + thread h
    (h0 = 0 with 2 threads: both hands; h0 = k with 1 thread: hand k)."""
    b, ht, i = wp.tid()
    h = ht + h0
    f = face_in[b, h, i]
    if f >= 0:
        w = uvs_in[b, h, i]
        d, n, c = face_signed_distance(mesh, f, w[0], w[1], w[2], points[b, h, i])
        r = radius[i] - allow
        if d < r:
            wp.atomic_add(terms, b, OBJPEN, r - d)


@wp.kernel
def hand_bounds(
    cull_inv: wp.array3d(dtype=wp.transform),
    geom_radius: wp.array(dtype=float),
    centers: wp.array3d(dtype=wp.vec3),
    spheres: wp.array2d(dtype=wp.vec4),
):
    """Bounding spheres (no gradient) for the culling passes: each primitive's world centre (its
    radius, ``geom_radius``, is fixed) and one sphere (centre, radius) around all of hand h."""
    b, h = wp.tid()
    n = geom_radius.shape[0]
    mean = wp.vec3(0.0)
    for g in range(n):
        c = wp.transform_get_translation(wp.transform_inverse(cull_inv[b, h, g]))
        centers[b, h, g] = c
        mean += c
    mean = mean / float(n)
    R = float(0.0)
    for g in range(n):
        R = wp.max(R, wp.length(centers[b, h, g] - mean) + geom_radius[g])
    spheres[b, h] = wp.vec4(mean[0], mean[1], mean[2], R)


@wp.func
def in_sphere(p: wp.vec3, c: wp.vec3, R: float, r: float) -> bool:
    """Can a sphere (p, r) (r < 0: a point deeper than -r) overlap a convex set inside the ball (c, R)?
    A depth-d point of the set has its d-ball inside the set, so |p - c| <= R - d: outside
    |p - c| < R + r, the set's SDF at p is >= r."""
    s = R + r
    q = p - c
    return s > 0.0 and wp.dot(q, q) < s * s


@wp.func
def overlap_mask(
    p: wp.vec3,
    r: float,
    b: int,
    h: int,
    cull_inv: wp.array3d(dtype=wp.transform),
    centers: wp.array3d(dtype=wp.vec3),
    geom_radius: wp.array(dtype=float),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
) -> int:
    """Bit g set where the sphere (p, r) overlaps hand h's capsule/box g (<= 32 primitives), tested
    on the primitives' bounding spheres first. ``cull_inv``: world->local transforms without gradient."""
    m = int(0)
    for g in range(geom_type.shape[0]):
        if in_sphere(p, centers[b, h, g], geom_radius[g], r):
            if geom_sdf_world(cull_inv[b, h, g], geom_type[g], geom_size[g], p) < r:
                m = m | (1 << g)
    return m


@wp.func
def masked_depth(
    p: wp.vec3,
    r: float,
    m: int,
    b: int,
    h: int,
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
) -> float:
    """Sum over the primitives in mask m of how deep the sphere (p, r) lies inside each (differentiable)."""
    depth = float(0.0)
    for g in range(geom_type.shape[0]):
        if (m >> g) & 1 != 0:
            depth += wp.max(r - geom_sdf_world(geom_inv[b, h, g], geom_type[g], geom_size[g], p), 0.0)
    return depth


@wp.kernel
def object_points_overlap(
    points: wp.array(dtype=wp.vec3),
    spheres: wp.array2d(dtype=wp.vec4),
    cull_inv: wp.array3d(dtype=wp.transform),
    centers: wp.array3d(dtype=wp.vec3),
    geom_radius: wp.array(dtype=float),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    allow: float,
    h0: int,
    mask: wp.array3d(dtype=int),
):
    """Culling pass of E_objpen (object -> hand): which primitives of hand h0 + thread h each object
    point lies inside (beyond ``allow``); ``spheres``, ``centers``: from :func:`hand_bounds`."""
    b, ht, o = wp.tid()
    h = ht + h0
    p = points[o]
    m = int(0)
    s = spheres[b, h]
    if in_sphere(p, wp.vec3(s[0], s[1], s[2]), s[3], -allow):
        m = overlap_mask(p, -allow, b, h, cull_inv, centers, geom_radius, geom_type, geom_size)
    mask[b, h, o] = m


@wp.kernel
def object_points_in_hand(
    points: wp.array(dtype=wp.vec3),
    mask: wp.array3d(dtype=int),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    allow: float,
    h0: int,
    terms: wp.array2d(dtype=float),
):
    """E_objpen (object -> hand): depth of object surface points inside the hands' capsules/boxes,
    beyond ``allow`` metres, over the primitives :func:`object_points_overlap` found."""
    b, ht, o = wp.tid()
    h = ht + h0
    m = mask[b, h, o]
    if m != 0:
        depth = masked_depth(points[o], -allow, m, b, h, geom_inv, geom_type, geom_size)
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

    Tested first on ``cull_inv`` (``geom_inv`` without gradient) so that the differentiable read
    and its contended adjoint atomic only happen for overlapping pairs (19 keypoints a hand: one
    launch, not worth a culling pass)."""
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
def hand_points_overlap(
    points: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    spheres: wp.array2d(dtype=wp.vec4),
    cull_inv: wp.array3d(dtype=wp.transform),
    centers: wp.array3d(dtype=wp.vec3),
    geom_radius: wp.array(dtype=float),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    mask: wp.array3d(dtype=int),
):
    """Culling pass of E_bimpen: which primitives of the other hand each collision sphere of hand h overlaps."""
    b, h, i = wp.tid()
    o = 1 - h
    p = points[b, h, i]
    m = int(0)
    s = spheres[b, o]
    if in_sphere(p, wp.vec3(s[0], s[1], s[2]), s[3], radius[i]):
        m = overlap_mask(p, radius[i], b, o, cull_inv, centers, geom_radius, geom_type, geom_size)
    mask[b, h, i] = m


@wp.kernel
def hand_points_in_other_hand(
    points: wp.array3d(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    mask: wp.array3d(dtype=int),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    terms: wp.array2d(dtype=float),
):
    """E_bimpen, both directions: depth of hand h's collision spheres inside the other hand's
    primitives, over those :func:`hand_points_overlap` found."""
    b, h, i = wp.tid()
    m = mask[b, h, i]
    if m != 0:
        depth = masked_depth(points[b, h, i], radius[i], m, b, 1 - h, geom_inv, geom_type, geom_size)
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
