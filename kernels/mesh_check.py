"""Mesh sanity checks on the device: triangle-triangle self-intersections via the mesh BVH."""

import warp as wp


@wp.func
def segment_hits_triangle(p: wp.vec3, q: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, eps: float) -> bool:
    """Moeller-Trumbore for the segment p-q: true if it crosses the triangle's interior by more than
    eps (barycentric and segment parameters; a relative tolerance)."""
    d = q - p
    e1 = b - a
    e2 = c - a
    h = wp.cross(d, e2)
    det = wp.dot(e1, h)
    scale = wp.length(e1) * wp.length(e2) * wp.length(d)
    if wp.abs(det) <= eps * scale:
        return False  # parallel or coplanar: not counted
    inv = 1.0 / det
    s = p - a
    u = inv * wp.dot(s, h)
    if u <= eps or u >= 1.0 - eps:
        return False
    qq = wp.cross(s, e1)
    v = inv * wp.dot(d, qq)
    if v <= eps or u + v >= 1.0 - eps:
        return False
    t = inv * wp.dot(e2, qq)
    return t > eps and t < 1.0 - eps


@wp.func
def triangles_intersect(a0: wp.vec3, a1: wp.vec3, a2: wp.vec3, b0: wp.vec3, b1: wp.vec3, b2: wp.vec3, eps: float) -> bool:
    if segment_hits_triangle(a0, a1, b0, b1, b2, eps) or segment_hits_triangle(a1, a2, b0, b1, b2, eps):
        return True
    if segment_hits_triangle(a2, a0, b0, b1, b2, eps) or segment_hits_triangle(b0, b1, a0, a1, a2, eps):
        return True
    return segment_hits_triangle(b1, b2, a0, a1, a2, eps) or segment_hits_triangle(b2, b0, a0, a1, a2, eps)


@wp.kernel
def count_self_intersections(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    indices: wp.array2d(dtype=int),
    eps: float,
    count: wp.array(dtype=int),
    example: wp.array(dtype=int),
):
    """Count pairs of triangles (sharing no vertex) that cross each other."""
    i = wp.tid()
    ia = indices[i, 0]
    ib = indices[i, 1]
    ic = indices[i, 2]
    a0 = points[ia]
    a1 = points[ib]
    a2 = points[ic]
    lo = wp.min(wp.min(a0, a1), a2)
    hi = wp.max(wp.max(a0, a1), a2)
    query = wp.mesh_query_aabb(mesh, lo, hi)
    j = int(0)
    while wp.mesh_query_aabb_next(query, j):
        if j > i:
            ja = indices[j, 0]
            jb = indices[j, 1]
            jc = indices[j, 2]
            shared = ja == ia or ja == ib or ja == ic or jb == ia or jb == ib or jb == ic or jc == ia or jc == ib or jc == ic
            if not shared:
                if triangles_intersect(a0, a1, a2, points[ja], points[jb], points[jc], eps):
                    if wp.atomic_add(count, 0, 1) == 0:
                        example[0] = i
                        example[1] = j
