"""Reuse of MuJoCo-Warp's own contacts between collision passes (``LiftProtocol.collide_every`` with
``contacts="mujoco"``): after a pass, every contact's two witness points (the nearest points of its two
geoms, ``pos -+ dist/2 * normal``) are anchored in their geoms' frames; on the substeps between passes,
the anchors move with the geoms and give the contact's new distance along its (world-fixed) normal and
its new midpoint -- the same first-order update as Newton's contact fast path
(``convert_newton_contacts_to_mjwarp_kernel``), on MuJoCo-Warp's single contact per geom pair.
"""

import warp as wp
# geom_xquat keeps MuJoCo's quaternion order (w first): rotate with MuJoCo-Warp's own functions for it
from mujoco_warp._src.math import quat_inv, rot_vec_quat


@wp.func
def _normal(frame: wp.mat33) -> wp.vec3:
    # MuJoCo's contact frame: the normal (geom 0 -> geom 1) is its first row
    return wp.vec3(frame[0, 0], frame[0, 1], frame[0, 2])


@wp.kernel
def reuse_contacts(
    anchor: int,
    nacon: wp.array(dtype=int),
    frame: wp.array(dtype=wp.mat33),
    geom: wp.array(dtype=wp.vec2i),
    worldid: wp.array(dtype=int),
    geom_xpos: wp.array2d(dtype=wp.vec3),
    geom_xquat: wp.array2d(dtype=wp.quat),
    local0: wp.array(dtype=wp.vec3),
    local1: wp.array(dtype=wp.vec3),
    dist: wp.array(dtype=float),
    pos: wp.array(dtype=wp.vec3),
):
    """anchor = 1 (after a collision pass): each contact's witness points ``pos -+ dist/2 * normal`` into its geoms'
    frames (local0, local1); anchor = 0 (a substep between passes): the anchors at the geoms' poses give the contact's
    distance along its normal and its midpoint (dist, pos)."""
    c = wp.tid()
    if c >= nacon[0]:
        return
    g = geom[c]
    w = worldid[c]
    n = _normal(frame[c])
    if anchor != 0:
        half = 0.5 * dist[c] * n
        local0[c] = rot_vec_quat(pos[c] - half - geom_xpos[w, g[0]], quat_inv(geom_xquat[w, g[0]]))
        local1[c] = rot_vec_quat(pos[c] + half - geom_xpos[w, g[1]], quat_inv(geom_xquat[w, g[1]]))
    else:
        p0 = rot_vec_quat(local0[c], geom_xquat[w, g[0]]) + geom_xpos[w, g[0]]
        p1 = rot_vec_quat(local1[c], geom_xquat[w, g[1]]) + geom_xpos[w, g[1]]
        dist[c] = wp.dot(n, p1 - p0)
        pos[c] = 0.5 * (p0 + p1)
