"""Penetration depths of a grasp on the collision geometry (validation, no simulation).

A hand's collision geometry is represented by *collision points* attached to links, each with
a radius: points along every capsule's axis carry the capsule radius (so radius - SDF(point) is
the depth of the capsule's deepest point, exact up to the axis spacing), points on a grid over
every box's surface (corners and edges included) carry radius 0. Depths are in metres and
accumulated per grasp with ``atomic_max`` (outputs start at 0, i.e. "not penetrating").
"""

import warp as wp

from .geometry import geom_sdf_world
from .sdf import SdfGrid, mesh_signed_distance, sdf_bounds


@wp.kernel
def hand_in_object(
    body_tf: wp.array3d(dtype=wp.transform),
    point_body: wp.array(dtype=int),
    point_local: wp.array2d(dtype=wp.vec3),
    point_radius: wp.array(dtype=float),
    mesh: wp.uint64,
    grid: SdfGrid,
    max_dist: float,
    cutoff: float,
    depth: wp.array(dtype=float),
    clearance: wp.array(dtype=float),
):
    """Deepest hand collision point inside the object, and the smallest hand-object gap.

    Points whose SDF lower bound (the grid) keeps them more than ``cutoff`` away skip the
    mesh query: their gap enters ``clearance`` as that lower bound (still > cutoff).
    """
    b, h, i = wp.tid()
    p = wp.transform_point(body_tf[b, h, point_body[i]], point_local[h, i])
    gap = sdf_bounds(grid, p)[0] - point_radius[i]
    if gap <= cutoff:
        d, n, c = mesh_signed_distance(mesh, grid, p, max_dist)
        gap = d - point_radius[i]
    wp.atomic_max(depth, b, -gap)
    wp.atomic_min(clearance, b, gap)


@wp.kernel
def object_in_hand(
    object_points: wp.array(dtype=wp.vec3),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    depth: wp.array(dtype=float),
):
    """Deepest object surface point inside any capsule/box of either hand."""
    b, h, i = wp.tid()
    p = object_points[i]
    worst = float(0.0)
    for g in range(geom_type.shape[0]):
        worst = wp.max(worst, -geom_sdf_world(geom_inv[b, h, g], geom_type[g], geom_size[g], p))
    wp.atomic_max(depth, b, worst)


@wp.kernel
def inter_hand(
    body_tf: wp.array3d(dtype=wp.transform),
    point_body: wp.array(dtype=int),
    point_local: wp.array2d(dtype=wp.vec3),
    point_radius: wp.array(dtype=float),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    depth: wp.array(dtype=float),
):
    """Deepest collision point of hand h inside a capsule/box of the other hand."""
    b, h, i = wp.tid()
    o = 1 - h
    p = wp.transform_point(body_tf[b, h, point_body[i]], point_local[h, i])
    worst = float(0.0)
    for g in range(geom_type.shape[0]):
        worst = wp.max(worst, point_radius[i] - geom_sdf_world(geom_inv[b, o, g], geom_type[g], geom_size[g], p))
    wp.atomic_max(depth, b, worst)


@wp.kernel
def self_penetration(
    keypoints: wp.array3d(dtype=wp.vec3),
    keypoint_radius: wp.array(dtype=float),
    self_mask: wp.array2d(dtype=int),
    geom_inv: wp.array3d(dtype=wp.transform),
    geom_type: wp.array(dtype=int),
    geom_size: wp.array(dtype=wp.vec3),
    depth: wp.array(dtype=float),
):
    """Deepest penetration of a keypoint sphere into a non-adjacent link of its own hand."""
    b, h, k = wp.tid()
    p = keypoints[b, h, k]
    worst = float(0.0)
    for g in range(geom_type.shape[0]):
        if self_mask[k, g] != 0:
            worst = wp.max(worst, keypoint_radius[k] - geom_sdf_world(geom_inv[b, h, g], geom_type[g], geom_size[g], p))
    wp.atomic_max(depth, b, worst)


@wp.kernel
def chain_clearance(
    body_tf: wp.array3d(dtype=wp.transform),
    point_body: wp.array(dtype=int),
    point_local: wp.array2d(dtype=wp.vec3),
    point_radius: wp.array(dtype=float),
    body_chain_joint: wp.array2d(dtype=int),
    mesh: wp.uint64,
    grid: SdfGrid,
    max_dist: float,
    cutoff: float,
    clearance: wp.array3d(dtype=float),
):
    """clearance[b, h, j]: smallest gap between the object and the links moved by joint j.

    ``body_chain_joint[body, j]`` is 1 where joint j moves the body (the joint's own link and
    its descendants). Used to close the fingers toward their contacts.
    """
    b, h, i = wp.tid()
    body = point_body[i]
    p = wp.transform_point(body_tf[b, h, body], point_local[h, i])
    gap = sdf_bounds(grid, p)[0] - point_radius[i]
    if gap <= cutoff:
        d, n, c = mesh_signed_distance(mesh, grid, p, max_dist)
        gap = d - point_radius[i]
    for j in range(body_chain_joint.shape[1]):
        if body_chain_joint[body, j] != 0:
            wp.atomic_min(clearance, b, h, j, gap)
