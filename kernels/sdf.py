"""Signed distance to a triangle mesh (``wp.Mesh``): negative inside, outward normals.

Exact, and cheap where it can be: a coarse grid of exact signed distances at its nodes
(``SdfGrid``) bounds the SDF anywhere by the 1-Lipschitz property, |SDF(p) - SDF(node)| <=
|p - node|. Where the bound decides the sign, one unsigned closest-point query gives the
exact distance; in the thin shell around the surface where it does not, the closest face's
normal decides it, and only points whose closest point lies on an edge or vertex pay for the
generalized winding number (~10x dearer). Outside the grid's box the point is outside.
"""

import warp as wp


@wp.struct
class SdfGrid:
    values: wp.array3d(dtype=float)  # exact signed distance at the nodes
    origin: wp.vec3  # node (0, 0, 0)
    cell: float  # node spacing
    lo: wp.vec3  # grid box (contains the object with a margin)
    hi: wp.vec3


@wp.func
def sdf_bounds(grid: SdfGrid, p: wp.vec3) -> wp.vec2:
    """(lower, upper) bound of the signed distance at p: the tightest of the eight bounds
    SDF(node) -+ |p - node| over the corners of p's grid cell."""
    if p[0] < grid.lo[0] or p[1] < grid.lo[1] or p[2] < grid.lo[2] or p[0] > grid.hi[0] or p[1] > grid.hi[1] or p[2] > grid.hi[2]:
        q = wp.max(grid.lo - p, wp.max(p - grid.hi, wp.vec3(0.0)))
        return wp.vec2(wp.length(q), 1.0e6)
    x = (p - grid.origin) / grid.cell
    i0 = wp.clamp(int(wp.floor(x[0])), 0, grid.values.shape[0] - 2)
    j0 = wp.clamp(int(wp.floor(x[1])), 0, grid.values.shape[1] - 2)
    k0 = wp.clamp(int(wp.floor(x[2])), 0, grid.values.shape[2] - 2)
    lo = float(-1.0e6)
    hi = float(1.0e6)
    for c in range(8):
        i = i0 + (c & 1)
        j = j0 + ((c >> 1) & 1)
        k = k0 + ((c >> 2) & 1)
        r = wp.length(p - (grid.origin + grid.cell * wp.vec3(float(i), float(j), float(k))))
        s = grid.values[i, j, k]
        lo = wp.max(lo, s - r)
        hi = wp.min(hi, s + r)
    return wp.vec2(lo, hi)


@wp.func
def closest_feature_point(mesh: wp.uint64, face: int, u: float, v: float, p: wp.vec3) -> wp.vec3:
    """The closest point of ``face`` to p, recomputed as a differentiable function of p.

    The BVH query is not differentiable; the closest point moves with p along an edge
    (and not at all inside a face, for the normal, or at a vertex), so we rebuild it here:
    Warp's barycentrics give position = u p0 + v p1 + (1 - u - v) p2.
    """
    p0 = wp.mesh_get_point(mesh, face * 3 + 0)
    p1 = wp.mesh_get_point(mesh, face * 3 + 1)
    p2 = wp.mesh_get_point(mesh, face * 3 + 2)
    w = 1.0 - u - v
    eps = 1.0e-4
    a = p0
    e = p1 - p0
    if u <= eps and v > eps and w > eps:
        a = p1
        e = p2 - p1
    elif v <= eps and u > eps and w > eps:
        a = p2
        e = p0 - p2
    elif not (w <= eps and u > eps and v > eps):
        return u * p0 + v * p1 + w * p2  # inside the face or at a vertex
    t = wp.clamp(wp.dot(p - a, e) / wp.dot(e, e), 0.0, 1.0)
    return a + t * e


@wp.func
def inside_face(u: float, v: float) -> bool:
    """The closest point (barycentrics u, v, 1 - u - v) lies inside its face, off every edge."""
    return wp.min(wp.min(u, v), 1.0 - u - v) > 1.0e-4


@wp.func
def closest_normal(mesh: wp.uint64, face: int, u: float, v: float, delta: wp.vec3, dist: float, sign: float) -> wp.vec3:
    """SDF gradient: the face normal where the closest point is inside a face (float32-safe),
    else the sign-corrected direction from the closest edge/vertex point."""
    if inside_face(u, v) or dist < 1.0e-9:
        return wp.mesh_eval_face_normal(mesh, face)
    return delta * (sign / dist)


@wp.func
def mesh_closest_face(mesh: wp.uint64, grid: SdfGrid, p: wp.vec3, max_dist: float):
    """(face, u, v, sign) of the mesh point closest to p: the BVH query alone, not differentiable.

    face = -1 where no face lies within ``max_dist`` (sign is then meaningless). One unsigned
    query finds the face; the grid bound gives the sign where it decides it, else (the thin
    shell around the surface) the face's normal where the closest point is inside the face,
    else the generalized winding number.
    """
    b = sdf_bounds(grid, p)
    face = int(-1)
    u = float(0.0)
    v = float(0.0)
    sign = float(1.0)
    # |SDF(p)| <= max(|lower|, |upper|): the closest face lies within that radius, and a BVH
    # query with a tight radius prunes far more of the tree (0.1 mm slack for rounding)
    max_dist = wp.min(max_dist, wp.max(wp.abs(b[0]), wp.abs(b[1])) + 1.0e-4)
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    if q.result:
        face = q.face
        u = q.u
        v = q.v
        if b[1] < 0.0:
            sign = -1.0
        elif b[0] <= 0.0:  # the bound leaves the sign open
            # exact on a closed, consistently oriented mesh where the closest point is inside a face
            if inside_face(u, v):
                if wp.dot(p - wp.mesh_eval_position(mesh, face, u, v), wp.mesh_eval_face_normal(mesh, face)) < 0.0:
                    sign = -1.0
            else:
                qw = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, 2.0, 0.5)
                if qw.result:
                    face = qw.face
                    u = qw.u
                    v = qw.v
                    sign = qw.sign
    return face, u, v, sign


@wp.func
def face_signed_distance(mesh: wp.uint64, face: int, u: float, v: float, sign: float, p: wp.vec3):
    """(signed distance, outward unit normal, closest point) of p to a closest face found by
    :func:`mesh_closest_face` -- differentiable in p, no BVH query."""
    c = closest_feature_point(mesh, face, u, v, p)
    delta = p - c
    dist = wp.length(delta)
    return sign * dist, closest_normal(mesh, face, u, v, delta, dist, sign), c


@wp.func
def mesh_signed_distance(mesh: wp.uint64, grid: SdfGrid, p: wp.vec3, max_dist: float):
    """(signed distance, outward unit normal = SDF gradient, closest point) of p.

    Far points (no face within ``max_dist``) return +max_dist.
    """
    face, u, v, sign = mesh_closest_face(mesh, grid, p, max_dist)
    d = max_dist
    n = wp.vec3(0.0, 0.0, 1.0)
    c = p
    if face >= 0:
        d, n, c = face_signed_distance(mesh, face, u, v, sign, p)
    return d, n, c


@wp.kernel
def grid_values(mesh: wp.uint64, origin: wp.vec3, cell: float, max_dist: float, values: wp.array3d(dtype=float)):
    """Exact signed distance (winding-number sign) at every grid node."""
    i, j, k = wp.tid()
    p = origin + cell * wp.vec3(float(i), float(j), float(k))
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, 2.0, 0.5)
    d = max_dist
    if q.result:
        d = q.sign * wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v))
    values[i, j, k] = d


@wp.kernel
def query_sdf(
    mesh: wp.uint64,
    grid: SdfGrid,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    dist: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
    closest: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    d, n, c = mesh_signed_distance(mesh, grid, points[i], max_dist)
    dist[i] = d
    normal[i] = n
    closest[i] = c
