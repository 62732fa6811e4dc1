"""Batched forward kinematics of a pair of hands (differentiable under ``wp.Tape``).

Layout: ``pose[b, h * pose_stride + k]`` holds hand ``h`` (0 = right, 1 = left) of grasp ``b``:
translation (3) | rotation 6-D (first two columns of R) (6) | joint angles. The model arrays
are indexed ``[h, link]`` so both hands (the left one mirrored) share one kernel.
"""

import warp as wp


@wp.func
def rot6d_to_matrix(a1: wp.vec3, a2: wp.vec3) -> wp.mat33:
    """Gram-Schmidt of the two columns (Zhou et al. 2019)."""
    b1 = wp.normalize(a1)
    b2 = wp.normalize(a2 - wp.dot(b1, a2) * b1)
    b3 = wp.cross(b1, b2)
    return wp.matrix_from_cols(b1, b2, b3)


@wp.func
def root_transform(pose: wp.array2d(dtype=float), b: int, o: int) -> wp.transform:
    t = wp.vec3(pose[b, o + 0], pose[b, o + 1], pose[b, o + 2])
    a1 = wp.vec3(pose[b, o + 3], pose[b, o + 4], pose[b, o + 5])
    a2 = wp.vec3(pose[b, o + 6], pose[b, o + 7], pose[b, o + 8])
    return wp.transform(t, wp.quat_from_matrix(rot6d_to_matrix(a1, a2)))


@wp.kernel
def hand_fk(
    pose: wp.array2d(dtype=float),
    pose_stride: int,
    body_parent: wp.array(dtype=int),
    body_joint: wp.array(dtype=int),
    body_pos: wp.array2d(dtype=wp.vec3),
    body_rot: wp.array2d(dtype=wp.quat),
    joint_axis: wp.array2d(dtype=wp.vec3),
    joint_pos: wp.array2d(dtype=wp.vec3),
    body_tf: wp.array3d(dtype=wp.transform),
):
    """World transform of every link; one thread per (grasp, hand), links in parent-first order."""
    b, h = wp.tid()
    o = h * pose_stride
    root = root_transform(pose, b, o)
    for k in range(body_parent.shape[0]):
        X = wp.transform(body_pos[h, k], body_rot[h, k])
        j = body_joint[k]
        if j >= 0:
            r = wp.quat_from_axis_angle(joint_axis[h, k], pose[b, o + 9 + j])
            a = joint_pos[h, k]
            X = X * wp.transform(a - wp.quat_rotate(r, a), r)
        p = body_parent[k]
        Xp = root
        if p >= 0:
            Xp = body_tf[b, h, p]
        body_tf[b, h, k] = Xp * X


@wp.kernel
def link_points(
    body_tf: wp.array3d(dtype=wp.transform),
    start: wp.array(dtype=int),
    index: wp.array(dtype=int),
    point_local: wp.array2d(dtype=wp.vec3),
    out: wp.array3d(dtype=wp.vec3),
):
    """World position of points fixed to links: one thread per (grasp, hand, link), over the
    link's points ``index[start[k]:start[k + 1]]``. One read of the link transform per thread:
    under wp.Tape its gradient is summed in registers and added once (a thread per point would
    add it atomically per point, all points of a link contending for one address)."""
    b, h, k = wp.tid()
    X = body_tf[b, h, k]
    for j in range(start[k], start[k + 1]):
        i = index[j]
        out[b, h, i] = wp.transform_point(X, point_local[h, i])


@wp.kernel
def link_points_each(
    body_tf: wp.array3d(dtype=wp.transform),
    point_body: wp.array(dtype=int),
    point_local: wp.array2d(dtype=wp.vec3),
    out: wp.array3d(dtype=wp.vec3),
):
    """The same points as :func:`link_points`, one thread per (grasp, hand, point): the faster
    layout when no gradient is wanted (nothing accumulates into the link transforms)."""
    b, h, i = wp.tid()
    out[b, h, i] = wp.transform_point(body_tf[b, h, point_body[i]], point_local[h, i])


@wp.kernel
def geom_inverse_transforms(
    body_tf: wp.array3d(dtype=wp.transform),
    geom_body: wp.array(dtype=int),
    geom_tf: wp.array2d(dtype=wp.transform),
    out: wp.array3d(dtype=wp.transform),
):
    """World -> primitive-frame transform of every collision primitive (capsule/box)."""
    b, h, g = wp.tid()
    out[b, h, g] = wp.transform_inverse(body_tf[b, h, geom_body[g]] * geom_tf[h, g])
