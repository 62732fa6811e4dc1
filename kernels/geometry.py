"""Signed distances to the hands' collision primitives (capsules along z, boxes)."""

import warp as wp

CAPSULE = wp.constant(0)
BOX = wp.constant(1)


@wp.func
def capsule_sdf(p: wp.vec3, radius: float, half_length: float) -> float:
    z = wp.clamp(p[2], -half_length, half_length)
    return wp.length(p - wp.vec3(0.0, 0.0, z)) - radius


@wp.func
def box_sdf(p: wp.vec3, half: wp.vec3) -> float:
    q = wp.vec3(wp.abs(p[0]) - half[0], wp.abs(p[1]) - half[1], wp.abs(p[2]) - half[2])
    outside = wp.length(wp.vec3(wp.max(q[0], 0.0), wp.max(q[1], 0.0), wp.max(q[2], 0.0)))
    return outside + wp.min(wp.max(q[0], wp.max(q[1], q[2])), 0.0)


@wp.func
def primitive_sdf(kind: int, size: wp.vec3, p_local: wp.vec3) -> float:
    """Signed distance (negative inside) of a point given in the primitive's frame."""
    if kind == CAPSULE:
        return capsule_sdf(p_local, size[0], size[1])
    return box_sdf(p_local, size)


@wp.func
def geom_sdf_world(inv_tf: wp.transform, kind: int, size: wp.vec3, p: wp.vec3) -> float:
    """Signed distance of world point p to a primitive whose world->local transform is inv_tf."""
    return primitive_sdf(kind, size, wp.transform_point(inv_tf, p))
