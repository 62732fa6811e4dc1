"""Signed distance to a triangle mesh (``wp.Mesh``): negative inside, outward normals."""

import warp as wp


@wp.func
def mesh_signed_distance(mesh: wp.uint64, p: wp.vec3, max_dist: float):
    """(signed distance, outward unit normal = SDF gradient, closest point) of p.

    Inside/outside comes from the generalized winding number (robust on clean manifolds;
    ``mesh_query_point_sign_normal`` misclassifies e.g. the centre of a sphere).

    The normal is the SDF gradient: the face normal where the closest point lies inside a face,
    else the (sign-corrected) direction from the closest edge/vertex point. Far points (beyond ``max_dist``) return +max_dist.
    """
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, 2.0, 0.5)
    d = max_dist
    n = wp.vec3(0.0, 0.0, 1.0)
    c = p
    if q.result:
        c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        delta = p - c
        dist = wp.length(delta)
        d = q.sign * dist
        w = 1.0 - q.u - q.v
        if wp.min(wp.min(q.u, q.v), w) > 1.0e-4 or dist < 1.0e-9:
            n = wp.mesh_eval_face_normal(mesh, q.face)  # exact inside a face (float32-safe)
        else:
            n = delta * (q.sign / dist)  # on an edge or vertex: direction to the closest point
    return d, n, c


@wp.kernel
def query_sdf(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    dist: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
    closest: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    d, n, c = mesh_signed_distance(mesh, points[i], max_dist)
    dist[i] = d
    normal[i] = n
    closest[i] = c
