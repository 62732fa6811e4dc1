"""The weighted bimanual grasp energy and its per-term breakdown, on Warp (differentiable).

E = w_fc E_fc + w_dis E_dis + w_pen E_objpen + w_spen E_selfpen + w_bimpen E_bimpen
    + w_joints E_joint + w_vew E_vew        (weights: :class:`bimanwarp.config.EnergyWeights`)

* E_dis: sum over the 8 chosen contacts of |gap + preload| (gap to the object surface, aimed
  ``cfg.preload`` into the object); with
  ``contact_model="sphere"`` (default) a candidate is the sphere of its capsule around it
  (gap = SDF(axis point) - radius), with ``"point"`` the candidate point itself.
* E_fc = ||G c||: G the 6 x 24 grasp matrix of the contacts, c the inward object normals.
* E_vew = det(G G^T)^(-1/2) (paper eq. 3), floored at ``vew_det_floor`` for collinear contacts.
* E_objpen: true depths both ways, counted beyond ``cfg.preload`` (default 0.0005 m) -- the
  hands' collision spheres (capsule axis points with the capsule radius, box surface grids)
  inside the object's SDF, plus object surface points and mesh vertices inside the hands'
  capsules/boxes (thin object edges cannot slip through); with ``preload = 0`` the same
  measure as the validator's penetration check, which never subtracts the preload.
* E_selfpen: keypoint spheres overlapping non-adjacent links of their own hand.
* E_bimpen: each hand's collision spheres inside the other hand's capsules/boxes (both ways).
* E_joint: distance of the 44 joint angles outside their limits.

Single-hand mode (``hand_mode="right"`` or ``"left"``, the DexGraspNet-style baselines): every
term is taken over that hand alone -- E_dis / E_fc / E_vew over its 4 contacts, E_objpen,
E_selfpen, E_joint over its points and joints -- and E_bimpen is 0; E_vew is reported but
weighted ``cfg.single_hand_vew`` (0: DexGraspNet's energy, which the paper's unimanual
baselines follow); the other hand's pose and
contacts do not enter the energy at all (its gradient is exactly 0). ``"both"`` (default) is the
bimanual energy, unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .config import DEFAULT, EnergyConfig
from .errors import BimanwarpError
from .grasps import ENERGY_TERMS
from .hand import HandPair, HandState
from .kernels import energy_terms as K
from .objects import ObjectModel

#: contact point set per EnergyConfig.contact_model
CONTACT_POINTS = {"sphere": "contact_spheres", "point": "contact_candidates"}

#: Which hands a grasp uses: both (BimanGrasp), or one (the single-hand baselines).
HAND_MODES = ("both", "right", "left")


def contact_geometry(hands: HandPair, contact_model: str) -> tuple[str, np.ndarray]:
    """The FK point set and the per-candidate radii (float32, (NC,)) that ``contact_model``
    measures contacts with: "sphere" the capsule spheres and their radii, "point" the candidate
    points with radius 0. Gap to the surface = SDF(point) - radius (kernels' ``contact_sums``)."""
    if contact_model not in CONTACT_POINTS:
        raise BimanwarpError(f"contact_model must be one of {', '.join(CONTACT_POINTS)}, got {contact_model!r}")
    r = hands.contact_radius_np
    return CONTACT_POINTS[contact_model], (r if contact_model == "sphere" else np.zeros_like(r))


def term_weights(cfg: EnergyConfig = DEFAULT.energy, hand_mode: str = "both") -> dict[str, float]:
    """``{term: weight}`` in :data:`ENERGY_TERMS` order for ``hand_mode``: in single-hand mode
    E_vew is weighted ``cfg.single_hand_vew`` (DexGraspNet's energy, see EnergyConfig)."""
    w = dict(zip(ENERGY_TERMS, cfg.weights.as_tuple()))
    if hand_mode in ("right", "left"):
        w["vew"] = cfg.single_hand_vew
    return w


@dataclass
class EnergyBuffers:
    """Device arrays of one energy evaluation for B grasps."""

    hand: HandState
    terms: wp.array  # (B, 7) unweighted terms, columns as ENERGY_TERMS
    total: wp.array  # (B,)
    force: wp.array
    torque: wp.array
    first: wp.array
    second: wp.array
    geom_inv_ng: wp.array  # gradient-free copy, for culling tests only
    # what the culling passes found (kernels/energy_terms.py): per collision sphere the object
    # face it penetrates (-1: none) and its (u, v, sign); per object point / collision sphere the
    # bit mask of the (other) hand's primitives it lies in
    pen_face: wp.array
    pen_uvs: wp.array
    contact_face: wp.array  # the same for the chosen contacts, (B, 2n)
    contact_uvs: wp.array
    obj_mask: wp.array
    bim_mask: wp.array
    geom_center: wp.array  # (B, 2, G) primitive centres and (B, 2) hand bounding spheres
    hand_sphere: wp.array

    def zero(self) -> None:
        for a in (self.terms, self.force, self.torque, self.first, self.second):
            a.zero_()


class Energy:
    """Evaluates the grasp energy of an object for batches of two-hand poses."""

    def __init__(self, obj: ObjectModel, hands: HandPair, cfg: EnergyConfig = DEFAULT.energy, seed: int = 0, bimanual: bool = True,
                 hand_mode: str = "both"):
        if hand_mode not in HAND_MODES:
            raise BimanwarpError(f"hand_mode must be one of {', '.join(HAND_MODES)}, got {hand_mode!r}")
        self.hand_mode = hand_mode
        #: first hand evaluated and number of hands: (0, 2) both, (0, 1) right, (1, 1) left
        self.h0, self.nh = {"both": (0, 2), "right": (0, 1), "left": (1, 1)}[hand_mode]
        self.obj, self.hands, self.cfg = obj, hands, cfg
        self.device = hands.device
        d = self.device
        self.mesh = obj.wp_mesh(d)
        self.grid = obj.sdf_grid(d)
        # object points tested inside the hands: surface samples plus the mesh vertices, which
        # sit on rims, edges and corners where a thin feature would slip between samples
        pts, _ = obj.surface_points(cfg.n_object_points, seed=seed)
        verts = obj.vertices
        if len(verts) > cfg.max_object_vertices:
            from .init import farthest_point_indices

            verts = verts[farthest_point_indices(verts, cfg.max_object_vertices, np.random.default_rng(seed))]
        self.object_points = wp.array(np.concatenate([pts, verts]).astype(np.float32), dtype=wp.vec3, device=d)
        self.weight_values = np.asarray(list(term_weights(cfg, hand_mode).values()), np.float32)
        self.weights = wp.array(self.weight_values, dtype=float, device=d)
        self.max_dist = float(DEFAULT.objects.sdf_max_dist)
        self.bimanual = bimanual and hand_mode == "both"
        min_radius = float(hands.contact_radius_np[hands.contact_radius_np > 0].min())
        if not 0.0 <= cfg.preload < min_radius:  # also rejects NaN
            raise BimanwarpError(f"preload must be in [0, {min_radius:g}) m (the thinnest capsule's radius), got {cfg.preload}")
        self.contact_points, radius = contact_geometry(hands, cfg.contact_model)
        #: the FK point sets the energy reads (surface points are not used: no FK or adjoint for them)
        self.points = (self.contact_points, "keypoints", "collision_points")
        self.contact_radius = wp.array(radius, dtype=float, device=d)
        assert len(ENERGY_TERMS) == K.N_TERMS
        if hands.n_geoms > 32:  # the culling passes keep one bit per primitive in an int32
            raise BimanwarpError(f"the penetration terms handle at most 32 collision primitives per hand, got {hands.n_geoms}")
        # bounding radius of each capsule (radius + half length) / box (half diagonal)
        size, kind = hands.geom_size.numpy(), hands.geom_type.numpy()
        self.geom_radius = wp.array(np.where(kind == 0, size[:, 0] + size[:, 1], np.linalg.norm(size, axis=1)).astype(np.float32), dtype=float, device=d)

    def allocate(self, batch: int, requires_grad: bool = True) -> EnergyBuffers:
        d, rg = self.device, requires_grad
        nc = self.hands.n_points("collision_points")
        return EnergyBuffers(
            hand=self.hands.allocate(batch, requires_grad=rg),
            terms=wp.zeros((batch, K.N_TERMS), dtype=float, device=d, requires_grad=rg),
            total=wp.zeros(batch, dtype=float, device=d, requires_grad=rg),
            force=wp.zeros(batch, dtype=wp.vec3, device=d, requires_grad=rg),
            torque=wp.zeros(batch, dtype=wp.vec3, device=d, requires_grad=rg),
            first=wp.zeros(batch, dtype=wp.vec3, device=d, requires_grad=rg),
            second=wp.zeros(batch, dtype=wp.mat33, device=d, requires_grad=rg),
            geom_inv_ng=wp.zeros((batch, 2, self.hands.n_geoms), dtype=wp.transform, device=d),
            pen_face=wp.zeros((batch, 2, nc), dtype=int, device=d),
            pen_uvs=wp.zeros((batch, 2, nc), dtype=wp.vec3, device=d),
            contact_face=wp.zeros((batch, 2 * DEFAULT.init.n_contacts), dtype=int, device=d),
            contact_uvs=wp.zeros((batch, 2 * DEFAULT.init.n_contacts), dtype=wp.vec3, device=d),
            obj_mask=wp.zeros((batch, 2, self.object_points.shape[0]), dtype=int, device=d),
            bim_mask=wp.zeros((batch, 2, nc), dtype=int, device=d),
            geom_center=wp.zeros((batch, 2, self.hands.n_geoms), dtype=wp.vec3, device=d),
            hand_sphere=wp.zeros((batch, 2), dtype=wp.vec4, device=d),
        )

    def evaluate(self, pose: wp.array, contacts: wp.array, buf: EnergyBuffers) -> EnergyBuffers:
        """Fill ``buf`` (records on an active wp.Tape). ``contacts``: (B, 2 * n) int32."""
        hp, d = self.hands, self.device
        B = pose.shape[0]
        n_per_hand = contacts.shape[1] // 2
        h0, nh = self.h0, self.nh
        n_contacts = nh * n_per_hand  # contacts entering E_dis / E_fc / E_vew
        buf.zero()
        if buf.contact_face.shape != contacts.shape:  # another contact count than the default
            buf.contact_face = wp.zeros(contacts.shape, dtype=int, device=d)
            buf.contact_uvs = wp.zeros(contacts.shape, dtype=wp.vec3, device=d)
        st = hp.forward(pose, buf.hand, self.points)
        cand = getattr(st, self.contact_points)
        wp.launch(K.contact_closest, dim=(B, n_contacts), inputs=[self.mesh.id, self.grid, cand, contacts, n_per_hand, h0 * n_per_hand,
                  self.max_dist], outputs=[buf.contact_face, buf.contact_uvs], device=d, record_tape=False)
        wp.launch(K.contact_sums, dim=(B, n_contacts), inputs=[self.mesh.id, cand, self.contact_radius, contacts, n_per_hand, h0 * n_per_hand,
                  self.max_dist, self.cfg.preload, buf.contact_face, buf.contact_uvs], outputs=[buf.terms, buf.force, buf.torque, buf.first, buf.second],
                  device=d)
        wp.launch(K.grasp_matrix_terms, dim=B, inputs=[n_contacts, self.cfg.vew_det_floor, buf.force, buf.torque, buf.first, buf.second],
                  outputs=[buf.terms], device=d)
        n_cp, n_op = hp.n_points("collision_points"), self.object_points.shape[0]
        allow = self.cfg.preload
        # culling passes (off the tape: they only decide which depths the next launch computes)
        wp.launch(K.hand_points_closest, dim=(B, nh, n_cp), inputs=[self.mesh.id, self.grid, st.collision_points, hp.collision_radius,
                  self.max_dist, allow, h0], outputs=[buf.pen_face, buf.pen_uvs], device=d, record_tape=False)
        wp.launch(K.hand_points_in_object, dim=(B, nh, n_cp), inputs=[self.mesh.id, st.collision_points, hp.collision_radius, allow, h0,
                  buf.pen_face, buf.pen_uvs], outputs=[buf.terms], device=d)
        geoms = [hp.geom_type, hp.geom_size]
        wp.copy(buf.geom_inv_ng, st.geom_inv)
        wp.launch(K.hand_bounds, dim=(B, 2), inputs=[buf.geom_inv_ng, self.geom_radius], outputs=[buf.geom_center, buf.hand_sphere],
                  device=d, record_tape=False)
        bounds = [buf.hand_sphere, buf.geom_inv_ng, buf.geom_center, self.geom_radius, *geoms]
        wp.launch(K.object_points_overlap, dim=(B, nh, n_op), inputs=[self.object_points, *bounds, allow, h0], outputs=[buf.obj_mask],
                  device=d, record_tape=False)
        wp.launch(K.object_points_in_hand, dim=(B, nh, n_op), inputs=[self.object_points, buf.obj_mask, st.geom_inv, *geoms, allow, h0],
                  outputs=[buf.terms], device=d)
        wp.launch(K.keypoint_self_penetration, dim=(B, nh, hp.n_points("keypoints")),
                  inputs=[st.keypoints, hp.keypoint_radius, buf.geom_inv_ng, st.geom_inv, *geoms, hp.self_mask, h0], outputs=[buf.terms], device=d)
        if self.bimanual:
            wp.launch(K.hand_points_overlap, dim=(B, 2, n_cp), inputs=[st.collision_points, hp.collision_radius, *bounds], outputs=[buf.bim_mask],
                      device=d, record_tape=False)
            wp.launch(K.hand_points_in_other_hand, dim=(B, 2, n_cp), inputs=[st.collision_points, hp.collision_radius, buf.bim_mask, st.geom_inv,
                      *geoms], outputs=[buf.terms], device=d)
        wp.launch(K.joint_limits, dim=(B, nh, hp.n_joints), inputs=[pose, hp.hand_dim, hp.joint_lower_wp, hp.joint_upper_wp, h0],
                  outputs=[buf.terms], device=d)
        wp.launch(K.weighted_total, dim=B, inputs=[buf.terms, self.weights], outputs=[buf.total], device=d)
        return buf

    def frozen_dims(self) -> np.ndarray | None:
        """Bool mask (pose_dim,) of the pose entries the energy ignores (the parked hand), or None."""
        if self.hand_mode == "both":
            return None
        m = np.zeros(self.hands.pose_dim, dtype=bool)
        other = 1 - self.h0
        m[other * self.hands.hand_dim:(other + 1) * self.hands.hand_dim] = True
        return m

    # -- convenience (host arrays in and out; tests, summaries)
    def _inputs(self, pose, contacts, requires_grad):
        pose = np.asarray(pose, dtype=np.float32)
        contacts = np.asarray(contacts, dtype=np.int32)
        if contacts.ndim != 2 or contacts.shape[0] != pose.shape[0] or contacts.shape[1] % 2:
            raise BimanwarpError(f"contacts must be (B, 2n) with B = {pose.shape[0]}, got {contacts.shape}")
        n_cand = self.hands.n_points("contact_candidates")
        if contacts.min() < 0 or contacts.max() >= n_cand:
            raise BimanwarpError(f"contact indices must be in [0, {n_cand})")
        p = self.hands.as_pose_array(pose, requires_grad=requires_grad)
        return p, wp.array(contacts, dtype=int, device=self.device)

    def terms(self, pose, contacts) -> dict[str, np.ndarray]:
        """Per-term (unweighted) energies and the total, as numpy arrays (B,)."""
        p, c = self._inputs(pose, contacts, False)
        buf = self.evaluate(p, c, self.allocate(p.shape[0], requires_grad=False))
        t = buf.terms.numpy()
        out = {name: t[:, i] for i, name in enumerate(ENERGY_TERMS)}
        out["total"] = buf.total.numpy()
        return out

    def value_and_grad(self, pose, contacts, term: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Total energy (or one unweighted term) per grasp and its gradient w.r.t. the pose."""
        p, c = self._inputs(pose, contacts, True)
        buf = self.allocate(p.shape[0], requires_grad=True)
        tape = wp.Tape()
        with tape:
            self.evaluate(p, c, buf)
        if term is None:
            out = buf.total
            tape.backward(grads={out: wp.ones(p.shape[0], dtype=float, device=self.device)})
            value = out.numpy().copy()
        else:
            col = ENERGY_TERMS.index(term)
            seed = np.zeros((p.shape[0], K.N_TERMS), np.float32)
            seed[:, col] = 1
            tape.backward(grads={buf.terms: wp.array(seed, dtype=float, device=self.device)})
            value = buf.terms.numpy()[:, col].copy()
        g = p.grad.numpy().copy()  # .numpy() of a CPU array is a view: copy before zeroing
        tape.zero()
        return value, g


def contact_terms_at(obj: ObjectModel, points: np.ndarray, device: str | None = None, cfg: EnergyConfig = DEFAULT.energy) -> dict[str, np.ndarray]:
    """E_dis, E_fc and E_vew of given contact positions (B, n, 3), n even (half per hand).

    The same kernels as the full energy, for contact sets that do not come from a hand pose.
    """
    from .device import resolve_device

    d = resolve_device(device)
    pts = np.asarray(points, dtype=np.float32)
    B, n, _ = pts.shape
    if n % 2:
        raise BimanwarpError(f"need an even number of contacts, got {n}")
    cand = wp.array(pts.reshape(B, 2, n // 2, 3), dtype=wp.vec3, device=d)
    idx = wp.array(np.tile(np.r_[np.arange(n // 2), np.arange(n // 2)], (B, 1)).astype(np.int32), dtype=int, device=d)
    terms = wp.zeros((B, K.N_TERMS), dtype=float, device=d)
    sums = [wp.zeros(B, dtype=wp.vec3, device=d) for _ in range(3)] + [wp.zeros(B, dtype=wp.mat33, device=d)]
    zero = wp.zeros(n // 2, dtype=float, device=d)
    mesh, max_dist = obj.wp_mesh(d).id, DEFAULT.objects.sdf_max_dist
    face, uvs = wp.zeros((B, n), dtype=int, device=d), wp.zeros((B, n), dtype=wp.vec3, device=d)
    wp.launch(K.contact_closest, dim=(B, n), inputs=[mesh, obj.sdf_grid(d), cand, idx, n // 2, 0, max_dist], outputs=[face, uvs], device=d)
    wp.launch(K.contact_sums, dim=(B, n), inputs=[mesh, cand, zero, idx, n // 2, 0, max_dist, 0.0, face, uvs], outputs=[terms, *sums], device=d)
    wp.launch(K.grasp_matrix_terms, dim=B, inputs=[n, cfg.vew_det_floor, *sums], outputs=[terms], device=d)
    t = terms.numpy()
    return {name: t[:, ENERGY_TERMS.index(name)] for name in ("dis", "fc", "vew")}
