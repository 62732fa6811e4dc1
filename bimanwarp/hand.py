"""The two-hand model: pose vectors -> link transforms -> world points, batched on Warp.

A grasp is ``[right, left]``, each ``t (3) | rot6d (6) | q (J)`` (31 numbers for the Shadow
Hand, 62 for the pair). The root frame of a hand is its palm link. The left hand is the right
hand's :class:`~bimanwarp.assets.HandSpec` mirrored by code (``HandModel(mirror=True)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import warp as wp

from .assets import HandSpec, PointSet, load_hand_spec
from .device import resolve_device
from .errors import BimanwarpError
from .kernels import fk as kfk

RIGHT, LEFT = 0, 1
SIDES = ("right", "left")


# ----------------------------------------------------------------------------- rotations
def rot6d_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): the first two columns of R, stacked column by column."""
    R = np.asarray(R)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def matrix_from_rot6d(r6: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (same as the kernel)."""
    r6 = np.asarray(r6, dtype=np.float64)
    a1, a2 = r6[..., :3], r6[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random rotation matrices (n, 3, 3)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def fk_numpy(spec: HandSpec, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Link rotations (NB, 3, 3) and origins (NB, 3) in the hand root frame, float64."""
    R = np.zeros((spec.n_bodies, 3, 3))
    t = np.zeros((spec.n_bodies, 3))
    for k in range(spec.n_bodies):
        Rk, tk = quat_to_matrix(spec.body_quat[k]), spec.body_pos[k].copy()
        j = spec.body_joint[k]
        if j >= 0:
            Rj = axis_angle_matrix(spec.joint_axis[k], q[j])
            a = spec.joint_pos[k]
            tk = tk + Rk @ (a - Rj @ a)
            Rk = Rk @ Rj
        p = spec.body_parent[k]
        if p >= 0:
            Rk, tk = R[p] @ Rk, R[p] @ tk + t[p]
        R[k], t[k] = Rk, tk
    return R, t


def primitive_sdf_numpy(g: dict, p: np.ndarray) -> np.ndarray:
    """Signed distance of points p (in the geom's link frame) to collision primitive g."""
    x = (np.asarray(p) - np.asarray(g["pos"])) @ quat_to_matrix(g["quat"])
    s = g["size"]
    if g["type"] == "capsule":
        z = np.clip(x[..., 2], -s[1], s[1])
        return np.linalg.norm(x - np.stack([0 * z, 0 * z, z], -1), axis=-1) - s[0]
    qd = np.abs(x) - np.asarray(s)
    return np.linalg.norm(np.maximum(qd, 0), axis=-1) + np.minimum(qd.max(-1), 0)


def tree_distance(parent: np.ndarray, a: int, b: int) -> int:
    def chain(k):
        out = []
        while k >= 0:
            out.append(k)
            k = parent[k]
        return out

    ca, cb = chain(a), chain(b)
    common = next(x for x in ca if x in cb)
    return ca.index(common) + cb.index(common)


def self_collision_mask(spec: HandSpec, min_tree_distance: int = 3) -> np.ndarray:
    """(NK, NG) 1 where keypoint k and collision geom g may collide within one hand.

    Pairs on links fewer than ``min_tree_distance`` joints apart are excluded, and so are
    pairs that already overlap at the zero and the relaxed pose (built-in contact, e.g. the
    thumb base against the palm).
    """
    kp = spec.keypoints
    mask = np.ones((len(kp), len(spec.collision)), dtype=np.int32)
    rest = [fk_numpy(spec, np.zeros(spec.n_joints)), fk_numpy(spec, spec.relaxed_pose)]
    for k in range(len(kp)):
        for g, geom in enumerate(spec.collision):
            if tree_distance(spec.body_parent, int(kp.body[k]), int(geom["body"])) < min_tree_distance:
                mask[k, g] = 0
                continue
            for R, t in rest:
                # keypoint centre expressed in the geom's link frame
                c = R[kp.body[k]] @ kp.pos[k] + t[kp.body[k]]
                c_local = R[geom["body"]].T @ (c - t[geom["body"]])
                if primitive_sdf_numpy(geom, c_local[None])[0] < kp.radius[k]:
                    mask[k, g] = 0
    return mask


def collision_points(spec: HandSpec, capsule_axis_points: int = 17, box_grid: int = 5) -> PointSet:
    """Points that stand for a hand's collision geometry, with radii: a sphere of radius r at p lies
    inside the link's primitive and touches its surface, so depth = r - SDF_object(p) is the
    primitive's penetration (exact up to the spacing).

    Capsules: ``capsule_axis_points`` points along the axis with the capsule radius. Boxes: a
    ``box_grid`` x ``box_grid`` grid on each face (corners and edges included), radius 0.
    """
    body, pos, rad = [], [], []
    u = np.linspace(-1.0, 1.0, box_grid)
    face = np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
    for g in spec.collision:
        R, c, s = quat_to_matrix(g["quat"]), np.asarray(g["pos"], dtype=np.float64), np.asarray(g["size"], dtype=np.float64)
        if g["type"] == "capsule":
            local = np.zeros((capsule_axis_points, 3))
            local[:, 2] = np.linspace(-s[1], s[1], capsule_axis_points)
            r = np.full(capsule_axis_points, s[0])
        else:
            pts = []
            for ax in range(3):
                others = [a for a in range(3) if a != ax]
                for sign in (-1.0, 1.0):
                    p = np.zeros((len(face), 3))
                    p[:, ax] = sign
                    p[:, others] = face
                    pts.append(p)
            local = np.unique(np.round(np.concatenate(pts), 9), axis=0) * s
            r = np.zeros(len(local))
        body.append(np.full(len(local), g["body"]))
        pos.append(local @ R.T + c)
        rad.append(r)
    return PointSet(body=np.concatenate(body).astype(np.int32), pos=np.concatenate(pos), radius=np.concatenate(rad))


def contact_spheres(spec: HandSpec) -> PointSet:
    """The contact candidates as spheres inside their link's primitive: a candidate on a capsule
    becomes the closest point of the capsule's axis with the capsule radius, one on a box stays
    where it is with radius 0. ``SDF(centre) - radius`` is then the gap between the object and
    the primitive around the candidate, 0 exactly when the capsule touches the surface there --
    the same spheres E_objpen and the validator's penetration check measure, so closing the gap
    (E_dis) no longer pushes the capsule into the object beside the candidate."""
    cc = spec.contact_candidates
    pos, rad = cc.pos.copy(), np.zeros(len(cc))
    for i in range(len(cc)):
        geoms = [g for g in spec.collision if g["body"] == cc.body[i]]
        if not geoms:
            raise BimanwarpError(f"contact candidate {i} is on link {spec.body_names[cc.body[i]]}, which has no collision primitive")
        g = min(geoms, key=lambda g: abs(primitive_sdf_numpy(g, cc.pos[i][None])[0]))
        if g["type"] == "capsule":
            R, c, s = quat_to_matrix(g["quat"]), np.asarray(g["pos"], dtype=np.float64), g["size"]
            z = np.clip(((cc.pos[i] - c) @ R)[2], -s[1], s[1])
            pos[i], rad[i] = c + R[:, 2] * z, s[0]
    return PointSet(body=cc.body.copy(), pos=pos, radius=rad)


@lru_cache(maxsize=64)
def _read_stl(path: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.load(path, force="mesh")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int32)


@dataclass(frozen=True)
class VisualMesh:
    """One visual mesh of a hand link: vertices (metres) and faces in the visual's own frame, which
    sits at ``pos`` / ``quat`` (w, x, y, z) in the link frame of ``body``."""

    body: int
    name: str
    key: tuple  # (file, scale, mirrored): equal keys share vertices and faces
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32, outward winding
    pos: np.ndarray  # (3,)
    quat: np.ndarray  # (4,) w, x, y, z


def visual_meshes(spec: HandSpec) -> list[VisualMesh]:
    """The visual meshes of a hand (``HandSpec.visual``) as arrays; a mirrored spec (the left hand)
    gets the reflected meshes (x -> -x in the mesh's own frame, winding flipped to stay outward)."""
    out = []
    for i, vis in enumerate(spec.visual):
        mirror = bool(vis.get("mirror", False))
        v, f = _read_stl(str(spec.folder / vis["file"]))
        v = v * np.asarray(vis["scale"], dtype=np.float64)
        if mirror:
            v, f = v * np.array([-1.0, 1.0, 1.0]), f[:, ::-1]
        out.append(VisualMesh(body=int(vis["body"]), name=str(vis.get("name", f"visual{i}")),
                              key=(vis["file"], tuple(vis["scale"]), mirror), vertices=v, faces=np.ascontiguousarray(f, dtype=np.int32),
                              pos=np.asarray(vis["pos"], dtype=np.float64), quat=np.asarray(vis["quat"], dtype=np.float64)))
    return out


# ----------------------------------------------------------------------------- models
class HandModel:
    """One articulated hand; ``mirror=True`` reflects it through its y-z plane (left hand)."""

    def __init__(self, spec: HandSpec | None = None, mirror: bool = False):
        base = spec or load_hand_spec()
        self.spec = base.mirrored() if mirror else base
        self.mirror = mirror

    @property
    def side(self) -> str:
        return "left" if self.mirror else "right"


@dataclass
class HandState:
    """Outputs of :meth:`HandPair.forward` for B grasps (Warp arrays on the pair's device)."""

    body_tf: wp.array  # (B, 2, NB) transforms
    contact_candidates: wp.array  # (B, 2, NC) vec3
    contact_spheres: wp.array  # (B, 2, NC) vec3 sphere centres, radii in HandPair.contact_radius_np
    keypoints: wp.array  # (B, 2, NK) vec3
    surface_points: wp.array  # (B, 2, NS) vec3
    collision_points: wp.array  # (B, 2, NP) vec3, radii in HandPair.collision_radius
    geom_inv: wp.array  # (B, 2, NG) world -> collision-primitive transforms

    @property
    def batch(self) -> int:
        return self.body_tf.shape[0]


class HandPair:
    """Two hands (right, left = mirrored right) evaluated for a batch of grasps on one device."""

    #: point sets evaluated by :meth:`forward`; ``collision_points`` (with radii) stand for the
    #: capsules/boxes in the penetration energy, as in the validator's penetration check
    POINT_SETS = ("contact_candidates", "contact_spheres", "keypoints", "surface_points", "collision_points")

    def __init__(self, spec: HandSpec | None = None, device: str | None = None):
        self.device = resolve_device(device)
        self.hands = (HandModel(spec, mirror=False), HandModel(spec, mirror=True))
        right, left = (h.spec for h in self.hands)
        self.spec = right
        self.n_joints = right.n_joints
        self.hand_dim = right.pose_dim
        self.pose_dim = 2 * self.hand_dim
        self.n_bodies = right.n_bodies
        d = self.device

        def pair(a, b, dtype):
            return wp.array(np.stack([a, b]).astype(np.float32), dtype=dtype, device=d)

        self.body_parent = wp.array(right.body_parent, dtype=int, device=d)
        self.body_joint = wp.array(right.body_joint, dtype=int, device=d)
        self.body_pos = pair(right.body_pos, left.body_pos, wp.vec3)
        # Warp quaternions are (x, y, z, w).
        self.body_rot = pair(right.body_quat[:, [1, 2, 3, 0]], left.body_quat[:, [1, 2, 3, 0]], wp.quat)
        self.joint_axis = pair(right.joint_axis, left.joint_axis, wp.vec3)
        self.joint_pos = pair(right.joint_pos, left.joint_pos, wp.vec3)
        self.point_body, self.point_local, self.point_groups = {}, {}, {}
        derived = ("collision_points", "contact_spheres")
        sets = {n: (getattr(right, n), getattr(left, n)) for n in self.POINT_SETS if n not in derived}
        sets["contact_spheres"] = (contact_spheres(right), contact_spheres(left))
        cp = collision_points(base := self.hands[0].spec)
        sets["collision_points"] = (cp, cp.mirrored() if self.hands[1].spec.mirrored_flag != base.mirrored_flag else cp)
        for name, (r, lft) in sets.items():
            self.point_body[name] = wp.array(r.body, dtype=int, device=d)
            self.point_local[name] = pair(r.pos, lft.pos, wp.vec3)
            # the points of each link (CSR: link k owns index[start[k]:start[k + 1]]) for kfk.link_points
            order = np.argsort(r.body, kind="stable")
            start = np.searchsorted(r.body[order], np.arange(self.n_bodies + 1))
            self.point_groups[name] = (wp.array(start.astype(np.int32), dtype=int, device=d), wp.array(order.astype(np.int32), dtype=int, device=d))
        self.collision_radius = wp.array(sets["collision_points"][0].radius.astype(np.float32), dtype=float, device=d)
        #: radii of contact_spheres (host side: Energy uploads the radii of its contact model)
        self.contact_radius_np = sets["contact_spheres"][0].radius.astype(np.float32)
        self.joint_lower = right.joint_lower.copy()
        self.joint_upper = right.joint_upper.copy()
        self.joint_lower_wp = wp.array(self.joint_lower.astype(np.float32), dtype=float, device=d)
        self.joint_upper_wp = wp.array(self.joint_upper.astype(np.float32), dtype=float, device=d)

        # collision primitives (capsules along z: radius, half-length; boxes: half extents)
        self.n_geoms = len(right.collision)
        self.geom_body = wp.array([g["body"] for g in right.collision], dtype=int, device=d)
        self.geom_type = wp.array([0 if g["type"] == "capsule" else 1 for g in right.collision], dtype=int, device=d)
        self.geom_size = wp.array([(list(g["size"]) + [0.0])[:3] for g in right.collision], dtype=wp.vec3, device=d)

        def tfs(spec):
            return [list(g["pos"]) + [g["quat"][1], g["quat"][2], g["quat"][3], g["quat"][0]] for g in spec.collision]

        self.geom_tf = wp.array(np.array([tfs(right), tfs(left)], dtype=np.float32), dtype=wp.transform, device=d)
        self.keypoint_radius = wp.array(right.keypoints.radius.astype(np.float32), dtype=float, device=d)
        self.self_mask_np = self_collision_mask(right)
        self.self_mask = wp.array(self.self_mask_np, dtype=int, device=d)

    # -- sizes
    def n_points(self, name: str) -> int:
        return self.point_local[name].shape[1]

    def allocate(self, batch: int, requires_grad: bool = False) -> HandState:
        d, rg = self.device, requires_grad
        return HandState(
            body_tf=wp.zeros((batch, 2, self.n_bodies), dtype=wp.transform, device=d, requires_grad=rg),
            **{n: wp.zeros((batch, 2, self.n_points(n)), dtype=wp.vec3, device=d, requires_grad=rg) for n in self.POINT_SETS},
            geom_inv=wp.zeros((batch, 2, self.n_geoms), dtype=wp.transform, device=d, requires_grad=rg),
        )

    # -- evaluation
    def as_pose_array(self, pose, requires_grad: bool = False) -> wp.array:
        """Validate and move a (B, pose_dim) pose batch onto the device."""
        if isinstance(pose, wp.array):
            if pose.ndim != 2 or pose.shape[1] != self.pose_dim or pose.dtype != wp.float32:
                raise BimanwarpError(f"pose must be a (B, {self.pose_dim}) float32 array, got {pose.shape} {pose.dtype}")
            return pose if str(pose.device) == self.device else wp.clone(pose, device=self.device)
        arr = np.asarray(pose, dtype=np.float32)
        if arr.ndim != 2 or arr.shape[1] != self.pose_dim:
            raise BimanwarpError(f"pose must have shape (B, {self.pose_dim}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise BimanwarpError("pose contains NaN or inf")
        return wp.array(arr, dtype=wp.float32, device=self.device, requires_grad=requires_grad)

    def forward(self, pose, state: HandState | None = None, points: tuple[str, ...] = POINT_SETS) -> HandState:
        """Link transforms and world points for a batch of grasps (records on an active wp.Tape)."""
        pose = self.as_pose_array(pose)
        B = pose.shape[0]
        if state is None:
            state = self.allocate(B, requires_grad=pose.requires_grad)
        wp.launch(
            kfk.hand_fk,
            dim=(B, 2),
            inputs=[pose, self.hand_dim, self.body_parent, self.body_joint, self.body_pos, self.body_rot, self.joint_axis, self.joint_pos],
            outputs=[state.body_tf],
            device=self.device,
        )
        wp.launch(kfk.geom_inverse_transforms, dim=(B, 2, self.n_geoms), inputs=[state.body_tf, self.geom_body, self.geom_tf],
                  outputs=[state.geom_inv], device=self.device)
        for name in points:
            if state.body_tf.requires_grad:  # one thread per link: its transform's adjoint summed in registers
                wp.launch(kfk.link_points, dim=(B, 2, self.n_bodies), inputs=[state.body_tf, *self.point_groups[name], self.point_local[name]],
                          outputs=[getattr(state, name)], device=self.device)
            else:  # no gradient: one thread per point (bitwise the same points, 4x faster on an H100)
                wp.launch(kfk.link_points_each, dim=(B, 2, self.n_points(name)), inputs=[state.body_tf, self.point_body[name], self.point_local[name]],
                          outputs=[getattr(state, name)], device=self.device)
        return state

    # -- pose helpers (numpy)
    def make_pose(self, t: np.ndarray, R: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Pack (B, 2, 3) translations, (B, 2, 3, 3) rotations, (B, 2, J) joints into (B, pose_dim)."""
        t, R, q = np.asarray(t), np.asarray(R), np.asarray(q)
        per_hand = np.concatenate([t, rot6d_from_matrix(R), q], axis=-1)
        return per_hand.reshape(per_hand.shape[0], self.pose_dim).astype(np.float32)

    def split_pose(self, pose: np.ndarray):
        """Inverse of :meth:`make_pose`: (t (B,2,3), R (B,2,3,3), q (B,2,J))."""
        p = np.asarray(pose, dtype=np.float64).reshape(-1, 2, self.hand_dim)
        return p[..., :3], matrix_from_rot6d(p[..., 3:9]), p[..., 9:]

    def random_pose(self, batch: int, seed: int = 0, spread: float = 0.3) -> np.ndarray:
        """Random roots (within ``spread`` m) and joints uniform within their limits."""
        rng = np.random.default_rng(seed)
        t = rng.uniform(-spread, spread, size=(batch, 2, 3))
        R = random_rotations(2 * batch, rng).reshape(batch, 2, 3, 3)
        q = rng.uniform(self.joint_lower, self.joint_upper, size=(batch, 2, self.n_joints))
        return self.make_pose(t, R, q)
