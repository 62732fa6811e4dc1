"""Physics validation of bimanual grasps: the paper's lift test on Newton + MuJoCo-Warp, and
the penetration check (../shared/REFERENCE.md, "Validation protocol").

**Lift test** (:class:`LiftTest`). One Newton model holds ``6 x B`` worlds: grasp ``b``, trial
``k`` is world ``6 b + k``. Every world holds

* both hands, built here from :class:`~bimanwarp.assets.HandSpec` data (the left hand is the
  mirrored right hand, exactly as :class:`~bimanwarp.hand.HandPair` evaluates it): 23 links
  each, the palm welded to the world at the grasp's root pose (a MuJoCo mocap body, posed per
  world), 22 hinges each with their limits, link masses/inertias and joint armature from the
  asset's MJCF (mirrored for the left hand), no tendons, no actuators of the asset; every hinge
  is a PD drive toward its grasp value (MuJoCo position actuator with Kp, clamped by the torque
  limit of :class:`~bimanwarp.config.LiftProtocol`; Kd as the joint's viscous damping, or inside
  the drive with ``LiftProtocol.damping = "drive"``). Collision shapes are exactly
  the spec's capsules and boxes; shapes of one hand do not collide with each other, the two
  hands collide with each other and with the object;
* the object: a free body, mass = density x mesh volume and the mesh's inertia tensor (not
  the decomposition's), its centre of mass at the world origin; its collision shape is a
  **CoACD convex decomposition** of the mesh (the paper's own choice for simulation; MuJoCo
  treats every mesh geom as its convex hull, so a concave object must be decomposed to keep
  its cavities). A convex object is used as its own hull. Decompositions are cached on disk
  (``$BIMANWARP_CACHE`` or ``~/.cache/bimanwarp``/coacd) keyed by the mesh's content hash and
  the CoACD parameters. Newton's mesh/SDF pipeline was not used: its SDF collision needs CUDA
  textures, so it would not run on CPU, and the decomposition is what the paper simulated.

The scene stays in the object frame in every world; the six trials differ only in their
**per-world gravity** (``Model.gravity`` is per world in Newton 1.8 and MuJoCo-Warp's
``opt.gravity`` is batched): -x, +x, -y, +y, -z, +z of the object frame. This is the same
physics as rotating the whole scene so that world gravity points along that axis, and the
displacement is read directly in the object frame (the hands do not move). Success of a trial:
the object's centre of mass moved less than ``threshold`` (2 cm) after 2 s = 120 control steps
at 60 Hz, each of ``substeps`` physics steps. The solver is ``SolverMuJoCo`` (each world its own
MuJoCo world: Newton's default for a multi-world model, the one argument Newton 1.9 deprecates left out)
on MuJoCo-Warp on the model's Warp device, CPU included (``use_mujoco_cpu=True`` would simulate
world 0 only); ``nconmax``/``njmax`` are per world. By default (``LiftProtocol.state_sync`` "control") the substeps of a
control step are MuJoCo-Warp steps of the solver's own Data, Newton's State pulled back once per control step
(:meth:`LiftTest._native_control_step`); "substep" calls ``SolverMuJoCo.step`` (push, step, pull) every substep.
On the CPU, ``LiftProtocol.engine`` "mujoco_c" steps each world's substeps with MuJoCo C instead (:class:`_MujocoC`: the
same converted model, MuJoCo C's contacts every substep, in threads).

Solver choices (numbers in :class:`~bimanwarp.config.LiftProtocol`): 16 substeps per control
step (dt = 1.04 ms; at 8, about MuJoCo's default 2 ms, marginal grasps slide off that hold at 16
and 32: the verdicts converge at 16, not at 8), implicitfast integration, **elliptic** friction
cones with ``impratio`` 10 and MuJoCo's default contact softness (solref 0.02 s, damping ratio 1), the Newton solver's
50 x 50 Hessian factored as one tile (``LiftProtocol.hessian``). With pyramidal cones and
impratio 1, MuJoCo's soft friction lets a box squeezed 1 mm between two fixed palms (mu = 3)
creep 9 cm and turn 60 deg in 2 s, which rigid Coulomb friction (and PhysX, the paper's
simulator) does not do. MuJoCo-Warp's own collision detection runs once per control step (``collide_every`` 0,
a 2 mm detection gap) and its contacts are refreshed on the substeps between (:class:`_ContactReuse`; the
verdicts of detection every substep, ``collide_every`` 1, on 151 of 152 CPU-checked grasps). The hand links feel gravity too (their weight deflects a PD-held
finger by ~2e-5 rad). Worlds with fewer grasps than the model holds replay the last grasp.
Screen (``LiftProtocol.screen_substeps``; by default at 5 substeps on CUDA for 1,000 grasps or more, else off): every trial at fewer substeps first, then only the
trials that fail there or move past ``screen_margin`` x the limits again at the protocol's substeps, in a smaller
companion model (:meth:`LiftTest.companion`) into whose worlds :meth:`LiftTest.run` packs any (grasp, trial) pairs.

**Penetration check** (:func:`penetration_depths`): true depths (m) on the collision geometry,
from the points of :func:`collision_points` (capsule axes with their radius, box surface grids)
against the object's exact SDF (:meth:`~bimanwarp.objects.ObjectModel.signed_distance`'s mesh
query), the mesh vertices plus ``n_object_points`` surface samples against the hands'
capsules/boxes, each hand's points against the other hand's primitives, and the keypoint
spheres against the non-adjacent links of their own hand (``HandPair.self_mask``).

**Strict protocol** (:data:`~bimanwarp.config.STRICT_VALIDATION`, :class:`~bimanwarp.config.StrictProtocol`;
after BODex / DexGraspBench): the same scene and drives, friction 0.6 and no gravity. From
t = 0 the PD targets ramp linearly over the 0.25 s (15 control steps) settle, without external
force, to the squeeze pose of the contact rule (:func:`contact_squeeze_targets`: the damped
least-squares joint step that pushes every hand collision point within 5 mm of the object 5 mm
along its inward normal, at most 0.1 rad a joint; the ramp is a small kernel launched before
each settle step, outside the captured CUDA graph, which reads the same target buffer), then a
constant force of
10 N per kg of object mass acts on the object's centre of mass along the trial's direction
(-x, +x, -y, +y, -z, +z) for 2 s (120 steps). The force is Newton's per-body external wrench
``State.body_f`` (world frame, linear part first, about the centre of mass), which
``SolverMuJoCo`` copies into MuJoCo-Warp's batched ``xfrc_applied[world, body]`` at every
substep (``apply_mjc_body_f_kernel``); a device array of all worlds' wrenches is built once and
copied into both state buffers at the start of the force phase (no host sync in the loop; the
captured CUDA graph reads the same buffers). Success of a trial: displacement < 5 cm and turn
< 15 deg from the pose at t = 0, relative to the fixed hands.

**Capacities**: contacts and constraint rows beyond ``LiftProtocol.nconmax`` / ``njmax`` per
world are dropped by MuJoCo-Warp without an error (it only prints). :meth:`LiftTest.run` reads
the solver's per-world overflow bits (``["overflow"]``, :data:`CAPACITY_OVERFLOW`) and
:func:`validate` re-runs the grasps that overflowed, only those, in a model with both doubled (at most
:data:`MAX_CAPACITY_REBUILDS` doublings; ``meta["capacity_rebuilds"]``, ``["capacity_reruns"]``) or raises, so no verdict
comes from a world that lost contacts. MuJoCo-Warp sizes its buffers to at least the
template world's own contacts, so the template parks the hands away from the object
(:data:`TEMPLATE_PARK_X`). (It also floors the solver tolerance at 1e-6 in float32.)

**Result** (:class:`ValidationResult`): per grasp success, displacement per trial, penetration
depths and a failure reason (``penetration`` / ``no contact`` / ``slipped``), with ``summary()``.
"""

from __future__ import annotations

import copy
import hashlib
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import warp as wp

from .assets import MIRROR, HandSpec
from .config import BROAD_PHASES, CONTACT_PIPELINES, collision_pass_text, DAMPING_MODES, DEFAULT_VALIDATION, ENGINES, HESSIAN_MODES, SCREEN_AUTO, SCREEN_AUTO_CUDA, SQUEEZE_RULES, STATE_SYNC_MODES, DecompositionConfig, LiftProtocol, PenetrationCheck, ValidationConfig
from .device import resolve_device
from .errors import BimanwarpError
from .hand import HandPair, fk_numpy, matrix_from_rot6d, quat_to_matrix
from .hand import collision_points as hand_collision_points
from .kernels import penetration_check as kpen

REASONS = ("ok", "penetration", "no contact", "slipped")
#: MuJoCo-Warp's ``OverflowType`` bits for dropped contacts or constraint rows (NEFC | NJMAX_NNZ |
#: BROADPHASE | NARROWPHASE | CCD; a test checks the value against mujoco_warp): a world that sets
#: one ran with contacts missing, so its verdict is not trusted
CAPACITY_OVERFLOW = 0b11111
#: the bit :meth:`LiftTest.run` sets (MuJoCo-Warp's NARROWPHASE) when Newton's contact pool
#: (contacts="newton": nconmax x worlds) filled in some collision pass
NEWTON_CONTACT_OVERFLOW = 0b01000
#: MuJoCo-Warp's ``OverflowType`` bits for a solve stopped at ``LiftProtocol.iterations`` / ``ls_iterations``
#: (ITERATIONS | LS_ITERATIONS): a solver setting, no contact lost. Their per-substep print is muted (a GPU
#: printf in a captured graph costs time; at the defaults the line search hit its limit a few times a run);
#: ``ValidationResult.meta["solver_limit_trials"]`` counts the trials where it happened
SOLVER_LIMIT = 0b110_0000_0000
#: Where the model's template puts the hands (m, +x right hand, -x left) until :meth:`LiftTest.run`
#: sets each world's grasp pose: away from the object and each other. MuJoCo-Warp sizes its
#: buffers to at least the template's own contacts, and with both hands at the origin, inside the
#: object, those were 90 contacts = 264 constraint rows, 6x what a grasp needs.
TEMPLATE_PARK_X = 2.0
#: capacity doublings (nconmax and njmax per world) :func:`validate` tries before it gives up
MAX_CAPACITY_REBUILDS = 2


# ----------------------------------------------------------------------------- small helpers
def quat_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (x, y, z, w), w >= 0.

    Shepperd's method on the whole batch at once (each matrix takes the branch of its largest of trace, m00, m11, m22:
    the one whose divisor is far from zero); one array pass per branch, not a Python loop per matrix (at 8,000 grasps
    the loop took ~0.2 s of every lift-test run's setup)."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    b0 = tr > 0
    b1 = ~b0 & (m00 > m11) & (m00 > m22)
    b2 = ~b0 & ~b1 & (m11 > m22)
    b3 = ~(b0 | b1 | b2)
    q = np.empty((len(m), 4))
    with np.errstate(invalid="ignore", divide="ignore"):  # each branch is computed only where it is taken
        for b, r, comps in (
            (b0, tr + 1.0, lambda s: (m21 - m12, m02 - m20, m10 - m01, None)),
            (b1, 1.0 + m00 - m11 - m22, lambda s: (None, m01 + m10, m02 + m20, m21 - m12)),
            (b2, 1.0 + m11 - m00 - m22, lambda s: (m01 + m10, None, m12 + m21, m02 - m20)),
            (b3, 1.0 + m22 - m00 - m11, lambda s: (m02 + m20, m12 + m21, None, m10 - m01)),
        ):
            if not b.any():
                continue
            s = 2.0 * np.sqrt(r[b])
            for k, c in enumerate(comps(s)):  # the branch's own component is s / 4, the others (difference or sum) / s
                q[b, k] = 0.25 * s if c is None else c[b] / s
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def _pose_array(grasps, hands: HandPair) -> np.ndarray:
    pose = getattr(grasps, "pose", grasps)
    pose = np.asarray(pose, dtype=np.float32)
    if pose.ndim != 2 or pose.shape[1] != hands.pose_dim:
        raise BimanwarpError(f"grasps must be a GraspSet or a (B, {hands.pose_dim}) pose array, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        bad = np.flatnonzero(~np.isfinite(pose).all(1))
        raise BimanwarpError(f"{len(bad)} of {len(pose)} grasp poses contain NaN or inf (grasps {', '.join(map(str, bad[:8]))}"
                             f"{', ...' if len(bad) > 8 else ''}); drop them first (GraspSet.select)")
    return pose


def trial_directions(random_rotations: int = 0, seed: int = 0) -> tuple:
    """The six axis directions of the protocol plus ``random_rotations`` uniformly random unit
    vectors (the gravity direction of a uniformly random rotation of the scene), for
    ``LiftProtocol.directions`` (``--random-rotations K``)."""
    from .config import TRIAL_DIRECTIONS

    v = np.random.default_rng(seed).normal(size=(int(random_rotations), 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return tuple(TRIAL_DIRECTIONS) + tuple(tuple(float(x) for x in d) for d in v)


# ----------------------------------------------------------------------------- hand physics data
@dataclass(frozen=True)
class HandInertials:
    """Per link (spec order): mass (kg), centre of mass and 3x3 inertia about it, in the link frame."""

    mass: np.ndarray  # (NB,)
    com: np.ndarray  # (NB, 3)
    inertia: np.ndarray  # (NB, 3, 3)

    def mirrored(self) -> "HandInertials":
        return HandInertials(self.mass, self.com @ MIRROR, MIRROR @ self.inertia @ MIRROR)


def hand_inertials(spec: HandSpec) -> HandInertials:
    """Link inertials of the (right) hand, compiled by MuJoCo from the asset's MJCF."""
    return _hand_inertials(spec.folder / f"{spec.name}_right.xml", spec.name, tuple(spec.body_names))


@lru_cache(maxsize=4)
def _hand_inertials(xml: Path, name: str, body_names: tuple) -> HandInertials:
    import mujoco

    if not xml.is_file():
        raise BimanwarpError(f"hand asset {name}: {xml} is missing (link masses for the lift test)")
    m = mujoco.MjModel.from_xml_path(str(xml))
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i).split(":")[-1]: i for i in range(1, m.nbody)}
    mass, com, inertia = [], [], []
    for link in body_names:
        if link not in names:
            raise BimanwarpError(f"hand asset {name}: link {link!r} is not in {xml.name}")
        i = names[link]
        Ri = quat_to_matrix(m.body_iquat[i])
        mass.append(float(m.body_mass[i]))
        com.append(np.array(m.body_ipos[i]))
        inertia.append(Ri @ np.diag(m.body_inertia[i]) @ Ri.T)
    return HandInertials(np.array(mass), np.array(com), np.array(inertia))


def collision_points(spec: HandSpec, cfg: PenetrationCheck = DEFAULT_VALIDATION.penetration):
    """(body (N,), local pos (N, 3), radius (N,)) of :func:`bimanwarp.hand.collision_points` at the check's density."""
    ps = hand_collision_points(spec, cfg.capsule_axis_points, cfg.box_grid)
    return ps.body, ps.pos, ps.radius


# ----------------------------------------------------------------------------- object collision
def convex_decomposition(obj, cfg: DecompositionConfig = DEFAULT_VALIDATION.decomposition, use_cache: bool = True):
    """Convex pieces [(vertices (n, 3), faces (m, 3)), ...] of the object (object frame, metres).

    A (nearly) convex object is its own hull; otherwise CoACD, cached on disk by content hash.
    """
    import trimesh

    # CoACD's output changes with the last bit of its input: the same object reloaded from a grasp
    # file (re-centred, 1e-17 m apart) would get other pieces. Rounded to 10 nm, it gets the same.
    verts = np.round(np.asarray(obj.vertices, dtype=np.float64), cfg.vertex_decimals) + 0.0  # + 0.0: no -0.0
    mesh = trimesh.Trimesh(verts, obj.faces, process=False)
    hull = mesh.convex_hull
    if mesh.volume >= cfg.convex_ratio * hull.volume:
        return [(np.asarray(hull.vertices), np.asarray(hull.faces))]
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(verts).tobytes())
    h.update(np.ascontiguousarray(obj.faces, dtype=np.int64).tobytes())
    h.update(repr((cfg.threshold, cfg.max_convex_hull, cfg.preprocess_resolution, cfg.seed)).encode())
    from .library import cache_dir

    path = cache_dir("coacd") / f"{h.hexdigest()}.npz"
    if use_cache and path.is_file():
        with np.load(path) as z:
            n = int(z["n"])
            return [(z[f"v{i}"], z[f"f{i}"]) for i in range(n)]
    try:
        import coacd
    except ImportError:
        raise BimanwarpError(f"{obj.name}: the object is not convex and coacd is not installed (pip install coacd)") from None
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(verts, np.asarray(obj.faces, np.int32)),
        threshold=cfg.threshold, max_convex_hull=cfg.max_convex_hull,
        preprocess_resolution=cfg.preprocess_resolution, seed=cfg.seed,
    )
    parts = [(np.asarray(v, np.float64), np.asarray(f, np.int32)) for v, f in parts]
    if not parts:
        raise BimanwarpError(f"{obj.name}: CoACD returned no convex pieces")
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, n=len(parts), **{f"v{i}": v for i, (v, _) in enumerate(parts)}, **{f"f{i}": fc for i, (_, fc) in enumerate(parts)})
        os.replace(tmp, path)
    return parts


# ----------------------------------------------------------------------------- penetration check
@dataclass
class PenetrationDepths:
    """Per grasp (B,), metres; 0 = not penetrating."""

    hand_in_object: np.ndarray  # deepest hand collision point inside the object
    object_in_hand: np.ndarray  # deepest object surface point inside a hand capsule/box
    inter_hand: np.ndarray  # deepest point of one hand inside the other (both directions)
    self: np.ndarray  # deepest keypoint sphere inside a non-adjacent link of its own hand
    #: smallest gap between the hands' collision geometry and the object (< 0: penetrating);
    #: exact up to ``PenetrationCheck.contact_distance``, a lower bound beyond it
    clearance: np.ndarray

    @property
    def hand_object(self) -> np.ndarray:
        return np.maximum(self.hand_in_object, self.object_in_hand)

    @property
    def total(self) -> np.ndarray:
        """The checked quantity: hand-object + inter-hand + self."""
        return self.hand_object + self.inter_hand + self.self

    def penetrating(self, cfg: PenetrationCheck) -> np.ndarray:
        """(B,) bool: the penetration check fails (total > ``cfg.max_total``, or not finite)."""
        return ~(self.total <= cfg.max_total)

    def no_contact(self, cfg: PenetrationCheck) -> np.ndarray:
        """(B,) bool: no hand within ``cfg.contact_distance`` of the object (or not finite)."""
        return ~(self.clearance <= cfg.contact_distance)

    def passes(self, cfg: PenetrationCheck) -> np.ndarray:
        """(B,) bool: the geometric checks pass -- neither penetrating nor out of contact."""
        return ~(self.penetrating(cfg) | self.no_contact(cfg))


class PenetrationChecker:
    """Penetration depths for batches of grasps of one object (device arrays built once)."""

    def __init__(self, obj, hands: HandPair, cfg: PenetrationCheck = DEFAULT_VALIDATION.penetration):
        self.obj, self.hands, self.cfg = obj, hands, cfg
        d = self.device = hands.device
        body, local, rad = collision_points(hands.hands[0].spec, cfg)
        body_l, local_l, rad_l = collision_points(hands.hands[1].spec, cfg)
        assert np.array_equal(body, body_l) and np.allclose(rad, rad_l)
        self.point_body = wp.array(body, dtype=int, device=d)
        self.point_local = wp.array(np.stack([local, local_l]).astype(np.float32), dtype=wp.vec3, device=d)
        self.point_radius = wp.array(rad.astype(np.float32), dtype=float, device=d)
        pts, _ = obj.surface_points(cfg.n_object_points, seed=0)
        self.object_points = wp.array(np.concatenate([obj.vertices, pts]).astype(np.float32), dtype=wp.vec3, device=d)
        self.mesh, self.grid = obj.wp_mesh(d), obj.sdf_grid(d)
        self.max_dist = 10.0
        self.n_points = len(body)

    def __call__(self, grasps) -> PenetrationDepths:
        hp, d = self.hands, self.device
        pose = _pose_array(grasps, hp)
        B = len(pose)
        st = hp.forward(pose)
        z = lambda: wp.zeros(B, dtype=float, device=d)  # noqa: E731
        hio, oih, inter, selfp = z(), z(), z(), z()
        clear = wp.full(B, 1.0e6, dtype=float, device=d)
        cutoff = self.cfg.contact_distance  # clearance is exact up to here, a lower bound beyond
        wp.launch(kpen.hand_in_object, dim=(B, 2, self.n_points), inputs=[
            st.body_tf, self.point_body, self.point_local, self.point_radius, self.mesh.id, self.grid, self.max_dist, cutoff],
            outputs=[hio, clear], device=d)
        wp.launch(kpen.object_in_hand, dim=(B, 2, self.object_points.shape[0]), inputs=[
            self.object_points, st.geom_inv, hp.geom_type, hp.geom_size], outputs=[oih], device=d)
        wp.launch(kpen.inter_hand, dim=(B, 2, self.n_points), inputs=[
            st.body_tf, self.point_body, self.point_local, self.point_radius, st.geom_inv, hp.geom_type, hp.geom_size],
            outputs=[inter], device=d)
        wp.launch(kpen.self_penetration, dim=(B, 2, hp.n_points("keypoints")), inputs=[
            st.keypoints, hp.keypoint_radius, hp.self_mask, st.geom_inv, hp.geom_type, hp.geom_size], outputs=[selfp], device=d)
        return PenetrationDepths(hio.numpy(), oih.numpy(), inter.numpy(), selfp.numpy(), clear.numpy())

    def chain_clearance(self, pose: np.ndarray, cutoff: float) -> np.ndarray:
        """(B, 2, J): smallest object gap of the links moved by each joint (see ``close_fingers``)."""
        hp, d = self.hands, self.device
        spec = hp.spec
        if not hasattr(self, "_chain"):
            chain = np.zeros((spec.n_bodies, spec.n_joints), dtype=np.int32)
            for k in range(spec.n_bodies):
                a = k
                while a >= 0:
                    if spec.body_joint[a] >= 0:
                        chain[k, spec.body_joint[a]] = 1
                    a = spec.body_parent[a]
            self._chain = wp.array(chain, dtype=int, device=d)
        B = len(pose)
        st = hp.forward(pose, points=())
        out = wp.full((B, 2, spec.n_joints), 1.0e6, dtype=float, device=d)
        wp.launch(kpen.chain_clearance, dim=(B, 2, self.n_points), inputs=[
            st.body_tf, self.point_body, self.point_local, self.point_radius, self._chain, self.mesh.id, self.grid,
            self.max_dist, cutoff], outputs=[out], device=d)
        return out.numpy()


def penetration_depths(obj, hands: HandPair, grasps, cfg: PenetrationCheck = DEFAULT_VALIDATION.penetration) -> PenetrationDepths:
    """Penetration depths (m) of a batch of grasps; see :class:`PenetrationChecker`."""
    return PenetrationChecker(obj, hands, cfg)(grasps)


def closed_targets(checker: PenetrationChecker, pose: np.ndarray, lift: LiftProtocol) -> np.ndarray:
    """PD targets (B, 2, J) with the fingers closed toward their contacts (``LiftProtocol.close_fingers``).

    ``lift.squeeze_rule`` "joint": joint j of a hand whose moved links come within
    ``close_distance`` of the object gets its target moved by ``close_fingers`` rad in the
    direction that decreases that clearance (central finite difference of the clearance, step
    1e-3 rad), clipped to the joint limits. "contact": :func:`contact_squeeze_targets`.
    """
    if lift.squeeze_rule not in SQUEEZE_RULES:
        raise BimanwarpError(f"LiftProtocol.squeeze_rule must be one of {', '.join(SQUEEZE_RULES)}, got {lift.squeeze_rule!r}")
    if lift.squeeze_rule == "contact":
        return contact_squeeze_targets(checker, pose, lift)
    hp = checker.hands
    J, D = hp.n_joints, hp.hand_dim
    q = pose.reshape(-1, 2, D)[:, :, 9:].astype(np.float64)
    target = q.copy()
    if lift.close_fingers <= 0:
        return target
    cut = lift.close_distance + 0.01
    base = checker.chain_clearance(pose, cut)
    eps = 1e-3
    for j in range(J):
        plus, minus = pose.copy().reshape(-1, 2, D), pose.copy().reshape(-1, 2, D)
        plus[:, :, 9 + j] += eps
        minus[:, :, 9 + j] -= eps
        g = (checker.chain_clearance(plus.reshape(pose.shape), cut)[:, :, j] - checker.chain_clearance(minus.reshape(pose.shape), cut)[:, :, j]) / (2 * eps)
        near = base[:, :, j] < lift.close_distance
        step = np.where(near & (np.abs(g) > 1e-6), -np.sign(g) * lift.close_fingers, 0.0)
        target[:, :, j] = np.clip(q[:, :, j] + step, hp.joint_lower[j], hp.joint_upper[j])
    return target


def _link_frames(checker: PenetrationChecker, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Link rotations (B, 2, NB, 3, 3) and origins (B, 2, NB, 3), object frame."""
    st = checker.hands.forward(np.ascontiguousarray(pose, dtype=np.float32), points=())
    tf = st.body_tf.numpy().astype(np.float64)  # (B, 2, NB, 7): p, quat x y z w
    return quat_to_matrix(tf[..., [6, 3, 4, 5]]), tf[..., :3]


def _points_on_links(R: np.ndarray, t: np.ndarray, body: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(B, 2, P, 3): points ``local`` (2, P, 3) of links ``body`` (P,) under link frames R, t."""
    return np.einsum("bhpij,hpj->bhpi", R[:, :, body], local) + t[:, :, body]


def collision_point_positions(checker: PenetrationChecker, pose: np.ndarray) -> np.ndarray:
    """(B, 2, P, 3) world positions (object frame) of the check's hand collision points."""
    R, t = _link_frames(checker, pose)
    return _points_on_links(R, t, checker.point_body.numpy(), checker.point_local.numpy().astype(np.float64))


def contact_squeeze_targets(checker: PenetrationChecker, pose: np.ndarray, lift: LiftProtocol, chunk: int = 1024) -> np.ndarray:
    """PD targets (B, 2, J) of the squeeze pose by the contact rule (after DexGraspBench's
    ``squeeze_qpos``: the contacts pushed along their normals into the object).

    Per hand, the contacts are its collision points within ``close_distance`` of the object
    (clearance = signed distance minus the point's radius); each should move ``squeeze_depth``
    (m) along the inward surface normal and not sideways. The joint step is the damped
    least-squares solution over all of them, dq = argmin sum_k |J_k dq + squeeze_depth n_k|^2 +
    ``squeeze_damping`` |dq|^2 (n_k: outward normal; J_k: the point's 3 x J position Jacobian,
    from central finite differences of the link frames, 1e-3 rad), each joint's step clipped
    to ``close_fingers`` rad and the target to the joint limits. A hand with no contact keeps
    its grasp values. The sums over contacts are taken per link through the contacts' first
    and second moments (a point k on link b moves by dp_b + dR_b l_k), so the cost is that of
    the links, not of the 1,400 points per hand.
    """
    hp = checker.hands
    J, D = hp.n_joints, hp.hand_dim
    pose = np.asarray(pose, dtype=np.float32).reshape(-1, 2 * D)
    B = len(pose)
    q = pose.reshape(B, 2, D)[:, :, 9:].astype(np.float64)
    target = q.copy()
    if lift.close_fingers <= 0 or B == 0:
        return target
    depth, lam, eps = float(lift.squeeze_depth), float(lift.squeeze_damping), 1e-3
    body = checker.point_body.numpy()
    local = checker.point_local.numpy().astype(np.float64)  # (2, P, 3)
    radius = checker.point_radius.numpy().astype(np.float64)
    for s in range(0, B, chunk):
        p = pose[s : s + chunk]
        n = len(p)
        # the base pose and the 2J joint perturbations (both hands' joint j at once: hands are independent)
        batch = np.repeat(p[:, None], 2 * J + 1, axis=1).reshape(n, 2 * J + 1, 2, D)
        for j in range(J):
            batch[:, 1 + 2 * j, :, 9 + j] += eps
            batch[:, 2 + 2 * j, :, 9 + j] -= eps
        R, t = _link_frames(checker, batch.reshape(-1, 2 * D))
        NB = R.shape[-3]
        R, t = R.reshape(n, 2 * J + 1, 2, NB, 3, 3), t.reshape(n, 2 * J + 1, 2, NB, 3)
        dR = (R[:, 1::2] - R[:, 2::2]) / (2 * eps)  # (n, J, 2, NB, 3, 3)
        dt = (t[:, 1::2] - t[:, 2::2]) / (2 * eps)  # (n, J, 2, NB, 3)
        x0 = _points_on_links(R[:, 0], t[:, 0], body, local)  # (n, 2, P, 3)
        dist, normal, _ = checker.obj.signed_distance(x0.reshape(-1, 3), device=checker.device)
        P = x0.shape[2]
        w = ((dist.reshape(n, 2, P) - radius) < lift.close_distance).astype(np.float64)  # (n, 2, P) contacts
        nrm = normal.reshape(n, 2, P, 3).astype(np.float64)
        onehot = np.zeros((P, NB))
        onehot[np.arange(P), body] = 1.0
        # per-link moments of the contacts: count, sum l, sum l l^T, sum n, sum n l^T
        S0 = np.einsum("bhp,pk->bhk", w, onehot, optimize=True)
        S1 = np.einsum("bhp,hpi,pk->bhki", w, local, onehot, optimize=True)
        S2 = np.einsum("bhp,hpi,hpj,pk->bhkij", w, local, local, onehot, optimize=True)
        N1 = np.einsum("bhp,bhpi,pk->bhki", w, nrm, onehot, optimize=True)
        M = np.einsum("bhp,bhpi,hpj,pk->bhkij", w, nrm, local, onehot, optimize=True)
        # A_jl = sum_k (dt_j + dR_j l_k) . (dt_l + dR_l l_k);  rhs_j = -depth sum_k (dt_j + dR_j l_k) . n_k
        A = (np.einsum("bjhki,blhki,bhk->bhjl", dt, dt, S0, optimize=True)
             + np.einsum("bjhki,blhkim,bhkm->bhjl", dt, dR, S1, optimize=True)
             + np.einsum("blhki,bjhkim,bhkm->bhjl", dt, dR, S1, optimize=True)
             + np.einsum("bjhkim,blhkin,bhkmn->bhjl", dR, dR, S2, optimize=True)) + lam * np.eye(J)
        rhs = -depth * (np.einsum("bjhki,bhki->bhj", dt, N1, optimize=True) + np.einsum("bjhkim,bhkim->bhj", dR, M, optimize=True))
        dq = np.linalg.solve(A, rhs[..., None])[..., 0]
        dq = np.clip(dq, -lift.close_fingers, lift.close_fingers) * (S0.sum(axis=2) > 0)[..., None]
        target[s : s + n] = np.clip(q[s : s + n] + dq, hp.joint_lower, hp.joint_upper)
    return target


# ----------------------------------------------------------------------------- lift test
@wp.kernel
def _lerp(a: wp.array(dtype=float), b: wp.array(dtype=float), alpha: float, out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = a[i] + alpha * (b[i] - a[i])


@wp.kernel
def _or_into(bits: wp.array(dtype=int), acc: wp.array(dtype=int)):
    i = wp.tid()
    acc[i] = acc[i] | bits[i]


@wp.kernel
def _peak(count: wp.array(dtype=wp.int32), peak: wp.array(dtype=int)):
    peak[0] = wp.max(peak[0], int(count[0]))


def check_contact_settings(lift: LiftProtocol) -> None:
    """One clear error for LiftProtocol's time step (``substeps``), drive damping (``damping``) and collision settings
    (``contacts``, ``collide_every``, ``contact_gap``, ``broad_phase``, ``hull_vertices``, ``contact_timeconst``, ``noslip_iterations``)."""
    if not (isinstance(lift.substeps, int) and 1 <= lift.substeps <= 256):
        raise BimanwarpError(f"LiftProtocol.substeps must be an integer in [1, 256] physics steps per control step, got {lift.substeps!r}")
    if lift.damping not in DAMPING_MODES:
        raise BimanwarpError(f"LiftProtocol.damping must be one of {', '.join(DAMPING_MODES)}, got {lift.damping!r}")
    if lift.state_sync not in STATE_SYNC_MODES:
        raise BimanwarpError(f"LiftProtocol.state_sync must be one of {', '.join(STATE_SYNC_MODES)}, got {lift.state_sync!r}")
    if lift.hessian not in HESSIAN_MODES:
        raise BimanwarpError(f"LiftProtocol.hessian must be one of {', '.join(HESSIAN_MODES)}, got {lift.hessian!r}")
    if lift.contacts not in CONTACT_PIPELINES:
        raise BimanwarpError(f"LiftProtocol.contacts must be one of {', '.join(CONTACT_PIPELINES)}, got {lift.contacts!r}")
    if lift.engine not in ENGINES:
        raise BimanwarpError(f"LiftProtocol.engine must be one of {', '.join(ENGINES)}, got {lift.engine!r}")
    if lift.engine == "mujoco_c" and (lift.contacts != "mujoco" or lift.state_sync != "control"):
        raise BimanwarpError("LiftProtocol.engine 'mujoco_c' steps MuJoCo C with its own contacts, the state handed over once "
                             f"per control step: it needs contacts='mujoco' and state_sync='control', got {lift.contacts!r} / {lift.state_sync!r}")
    if lift.broad_phase not in BROAD_PHASES:
        raise BimanwarpError(f"LiftProtocol.broad_phase must be one of {', '.join(BROAD_PHASES)}, got {lift.broad_phase!r}")
    if not (isinstance(lift.collide_every, int) and 0 <= lift.collide_every and (lift.collide_every == 0 or lift.substeps % lift.collide_every == 0)):
        raise BimanwarpError(f"LiftProtocol.collide_every must be 0 (one collision pass per control step) or a divisor of "
                             f"substeps ({lift.substeps}), got {lift.collide_every!r}")
    if not (np.isfinite(lift.contact_gap) and 0.0 <= lift.contact_gap <= 0.05):
        raise BimanwarpError(f"LiftProtocol.contact_gap must be in [0, 0.05] m, got {lift.contact_gap!r}")
    if lift.contact_timeconst is not None and not (np.isfinite(lift.contact_timeconst) and 0.0 < lift.contact_timeconst <= 1.0):
        raise BimanwarpError(f"LiftProtocol.contact_timeconst must be None or in (0, 1] s, got {lift.contact_timeconst!r}")
    if not (isinstance(lift.hull_vertices, int) and (lift.hull_vertices == 0 or lift.hull_vertices >= 4)):
        raise BimanwarpError(f"LiftProtocol.hull_vertices must be 0 (every vertex) or at least 4, got {lift.hull_vertices!r}")
    if not (isinstance(lift.noslip_iterations, int) and 0 <= lift.noslip_iterations <= 1000):
        raise BimanwarpError(f"LiftProtocol.noslip_iterations must be an integer in [0, 1000], got {lift.noslip_iterations!r}")
    sc = lift.screen_substeps
    if not (isinstance(sc, int) and (sc in (0, SCREEN_AUTO) or (1 <= sc < lift.substeps and (lift.collide_every == 0 or sc % lift.collide_every == 0)))):
        raise BimanwarpError(f"LiftProtocol.screen_substeps must be 0 (off), -1 (auto: {SCREEN_AUTO_CUDA} on CUDA for 1,000 grasps or more, else off) or "
                             f"fewer than substeps ({lift.substeps}) and a multiple of collide_every ({lift.collide_every}), got {sc!r}")
    sc = max(sc, 0)  # (auto: the checks below as without a screen; on_device() resolves it where the lift test runs)
    if not (np.isfinite(lift.screen_margin) and 0.0 < lift.screen_margin <= 1.0):
        raise BimanwarpError(f"LiftProtocol.screen_margin must be in (0, 1], got {lift.screen_margin!r}")
    if not (np.isfinite(lift.screen_capacity) and 0.0 < lift.screen_capacity <= 1.0):
        raise BimanwarpError(f"LiftProtocol.screen_capacity must be in (0, 1], got {lift.screen_capacity!r}")
    es = lift.screen_early_step
    if not (isinstance(es, (int, np.integer)) and not isinstance(es, bool) and (es == 0 or (sc and 0 < es < lift.steps))):
        raise BimanwarpError(f"LiftProtocol.screen_early_step must be 0 (off) or, with a screen, a control step in 1..{lift.steps - 1}, got {es!r}")
    if es and lift.overlap_companion:
        raise BimanwarpError("LiftProtocol: screen_early_step and overlap_companion exclude each other (each hides the screen's "
                             "companion behind another run); set one")
    if not (np.isfinite(lift.screen_early_move) and lift.screen_early_move >= 0.0):
        raise BimanwarpError(f"LiftProtocol.screen_early_move must be >= 0 m, got {lift.screen_early_move!r}")
    if lift.noslip_iterations > 0 and lift.integrator == "discrete":
        raise BimanwarpError("LiftProtocol.noslip_iterations needs integrator 'euler', 'implicitfast' or 'implicit' "
                             "(MuJoCo-Warp has no noslip solver for the discrete integrator)")


class _ContactReuse:
    """MuJoCo-Warp's contacts reused between collision passes (``contacts="mujoco"``, ``collide_every`` K > 1).

    MuJoCo-Warp detects contacts in ``fwd_position`` (``collision_driver.collision``) every substep. With
    reuse, :func:`install_contact_reuse_hook` makes that call run the real detection only when ``detect``
    is set (the first substep of every K), then anchor each contact's two witness points in its geoms'
    frames (:mod:`bimanwarp.kernels.contact_reuse`); on the other substeps it moves the anchors with the
    geoms (``geom_xpos``/``geom_xquat``, already at this substep's pose) and writes each contact's new
    distance along its normal and its midpoint: Newton's contact fast path on MuJoCo-Warp's own contacts.
    Every geom's gap is half of ``contact_gap`` (margin 0), so a pair closer than the gap at a pass is a
    contact whose row stays inactive until it touches (MuJoCo-Warp >= 4 detects below margin + gap and makes
    a row below the margin, ``includemargin``).
    """

    def __init__(self, solver, contact_gap: float):
        from .kernels import contact_reuse as kreuse

        self.k = kreuse
        d = solver.mjw_data
        solver.mjw_model.geom_gap.fill_(0.5 * float(contact_gap))  # pair gap = the sum; margin stays 0 (rows active below it)
        self.local0 = wp.zeros(d.naconmax, dtype=wp.vec3, device=d.contact.dist.device)
        self.local1 = wp.zeros_like(self.local0)
        self.detect = True
        self.passes = 0  # detection passes run (on CUDA: captured, so counted once per graph)
        d._bimanwarp_contact_reuse = self  # read by the hook: MuJoCo-Warp passes this Data to collision()

    def __call__(self, collide, m, d, *args, **kwargs):
        c = d.contact
        if self.detect:
            self.passes += 1
            collide(m, d, *args, **kwargs)
        wp.launch(self.k.reuse_contacts, dim=d.naconmax, inputs=[int(self.detect), d.nacon, c.frame, c.geom, c.worldid, d.geom_xpos, d.geom_xquat],
                  outputs=[self.local0, self.local1, c.dist, c.pos], device=c.dist.device)


def _mujoco_warp_release_in(releases: tuple[str, ...]) -> bool:
    """Whether the installed MuJoCo-Warp's version starts with one of ``releases`` (the ones a hook was checked against)."""
    import mujoco_warp

    return str(getattr(mujoco_warp, "__version__", "")).startswith(releases)


def _install_wrappers(flag: str, wrappers) -> None:
    """Put each ``(module, name, wrapper)`` in place of ``module.name``: the wrapper marked with ``flag`` (how a hook
    tells it is installed already) and ``__wrapped__`` (the function it wraps)."""
    for module, name, wrapper in wrappers:
        setattr(wrapper, flag, True)
        wrapper.__wrapped__ = getattr(module, name)
        setattr(module, name, wrapper)


def install_contact_reuse_hook() -> bool:
    """Wrap MuJoCo-Warp's ``collision_driver.collision`` (looked up by ``forward.fwd_position`` at every call) so
    that a Data carrying a :class:`_ContactReuse` detects or refreshes as it says; any other Data collides as
    before. Idempotent; returns False where this MuJoCo-Warp has no such function (contact reuse then refused)."""
    try:
        from mujoco_warp._src import collision_driver as cd, forward as fwd
    except ImportError:
        return False
    if getattr(fwd, "collision_driver", None) is not cd or not callable(getattr(cd, "collision", None)):
        return False
    if getattr(cd.collision, "_bimanwarp_reuse_hook", False):
        return True
    collide = cd.collision

    def collision(m, d, *args, **kwargs):
        reuse = getattr(d, "_bimanwarp_contact_reuse", None)
        if reuse is None:
            return collide(m, d, *args, **kwargs)
        return reuse(collide, m, d, *args, **kwargs)

    _install_wrappers("_bimanwarp_reuse_hook", [(cd, "collision", collision)])
    return True


class _KeptScratch:
    """MuJoCo-Warp's per-call scratch memory of one lift test's Data, allocated once and kept.

    MuJoCo-Warp allocates a collision context at every collision pass. That is its EPA and multi-CCD buffers, about
    0.7 MB per world. It also allocates a solver context at every solve: the Newton solver's per-world vectors and
    Hessian, about 0.02 MB per world, sixteen times per control step: about 1.05 MB per world and control step in all
    (the demo basin, measured on the CPU). On CUDA a control step is captured as a graph, and the graph owns every
    allocation made inside it. CUDA keeps graph memory in a pool of its own, apart from Warp's, until it is trimmed,
    even after the graph is gone; a later model's arrays cannot use it.

    With the hooks of :func:`install_kept_scratch_hook`, this test's Data gets the context built at its first call
    every time after. The context is the same one MuJoCo-Warp builds (``prepare_collision_context`` /
    ``create_solver_context``), and the arrays that call creates zeroed are zeroed again. Everything else in it is
    ``wp.empty`` scratch, whose old contents MuJoCo-Warp overwrites or never uses (tile loads of ``cone_weight`` read
    rows past the written ones and discard them). So the results are bit for bit the same, also with every float of the
    kept contexts set to NaN before a run (tests/test_validate.py; on CUDA, tests/gpu under MuJoCo-Warp's determinism).

    ``contexts`` counts the contexts built for this Data: two (one collision, one solver context) in a steady run."""

    def __init__(self, solver):
        self.collision = None
        self.solver = {}  # (inplace_cholesky, dense_hessian, the one-tile limit) -> the kept SolverContext
        self.contexts = 0
        solver.mjw_data._bimanwarp_kept_scratch = self  # read by the hooks: MuJoCo-Warp passes this Data down

    def collision_context(self, prepare, m, d):
        if self.collision is None:
            self.collision = prepare(m, d)
            self.contexts += 1
        return self.collision

    def solver_context(self, create, m, d, inplace_cholesky, dense_hessian):
        from mujoco_warp._src import types as mjt

        key = (bool(inplace_cholesky), bool(dense_hessian), mjt.H_ONE_TILE_MAX)  # the limit sizes the Hessian's factor
        ctx = self.solver.get(key)
        if ctx is None:
            ctx = self.solver[key] = create(m, d, inplace_cholesky=inplace_cholesky, dense_hessian=dense_hessian)
            self.contexts += 1
        else:  # the fields create_solver_context makes with wp.zeros (the gradient's padding columns are read as zero)
            for name in KEPT_SCRATCH_ZEROED:
                a = getattr(ctx, name, None)
                if a is not None:
                    a.zero_()
        return ctx


#: the MuJoCo-Warp releases whose collision and solver contexts :class:`_KeptScratch` keeps (checked bit for bit in the
#: tests); on any other release each call allocates its own, as MuJoCo-Warp does
KEPT_SCRATCH_MUJOCO_WARP = ("4.1.",)
#: the SolverContext fields MuJoCo-Warp 4.1's create_solver_context allocates with wp.zeros (the rest: wp.empty)
KEPT_SCRATCH_ZEROED = ("grad", "qfrc_smooth_eff")


def install_kept_scratch_hook() -> bool:
    """Wrap MuJoCo-Warp's ``collision_driver.prepare_collision_context`` and ``solver.create_solver_context``. Both are
    looked up as module globals at every call. A Data carrying a :class:`_KeptScratch` gets its kept contexts; any other
    Data gets fresh ones, as before. Idempotent. Returns False on a MuJoCo-Warp release not in
    :data:`KEPT_SCRATCH_MUJOCO_WARP`, or one without these functions; each call then allocates, as MuJoCo-Warp does."""
    try:
        from mujoco_warp._src import collision_driver as cd, solver as mjs
    except ImportError:
        return False
    if not _mujoco_warp_release_in(KEPT_SCRATCH_MUJOCO_WARP):
        return False
    if not (callable(getattr(cd, "prepare_collision_context", None)) and callable(getattr(mjs, "create_solver_context", None))):
        return False
    if getattr(cd.prepare_collision_context, "_bimanwarp_kept_scratch", False):
        return True
    prepare, create = cd.prepare_collision_context, mjs.create_solver_context

    def prepare_collision_context(m, d):
        kept = getattr(d, "_bimanwarp_kept_scratch", None)
        return prepare(m, d) if kept is None else kept.collision_context(prepare, m, d)

    def create_solver_context(m, d, inplace_cholesky=False, dense_hessian=True):
        kept = getattr(d, "_bimanwarp_kept_scratch", None)
        if kept is None:
            return create(m, d, inplace_cholesky=inplace_cholesky, dense_hessian=dense_hessian)
        return kept.solver_context(create, m, d, inplace_cholesky, dense_hessian)

    _install_wrappers("_bimanwarp_kept_scratch", [(cd, "prepare_collision_context", prepare_collision_context),
                                                  (mjs, "create_solver_context", create_solver_context)])
    return True


class _MujocoC:
    """``LiftProtocol.engine`` "mujoco_c": the lift test's worlds stepped by MuJoCo C (``mujoco.mj_step``) on the CPU.

    Newton converts the model once into a MuJoCo model (``SolverMuJoCo.mj_model``) and a batched MuJoCo-Warp one; the
    run's setup (hand poses, targets, gravity, parked worlds) goes into the latter as for MuJoCo-Warp. At a run's
    start (:meth:`start`) every world gets a MuJoCo C ``MjData`` with its coordinates, velocities, controls, applied
    forces and mocap poses (the hands' fixed roots), and a model: the MuJoCo model with the batched fields of world 0,
    copied per distinct value of the fields that differ between worlds (gravity: one per trial direction). Every control
    step (:meth:`step`) hands the controls and forces Newton wrote into each world's data, steps each world ``substeps``
    times (in threads: MuJoCo releases the GIL) and writes the coordinates and velocities back, from which Newton's
    State is updated. Contacts are MuJoCo C's, detected every substep."""

    #: the MuJoCo-Warp Data fields a world's MjData starts from
    DATA_FIELDS = ("qpos", "qvel", "act", "ctrl", "qfrc_applied", "xfrc_applied", "mocap_pos", "mocap_quat", "qacc_warmstart")
    #: the Option fields MuJoCo-Warp keeps per world (those MuJoCo C has)
    OPTION_FIELDS = ("gravity", "wind", "magnetic", "density", "viscosity", "tolerance", "ls_tolerance")

    def __init__(self, solver, n_worlds: int, threads: int | None = None):
        import dataclasses

        self.solver, self.n_worlds = solver, int(n_worlds)
        mm, mw = solver.mj_model, solver.mjw_model
        self.model_fields = []  # the batched MuJoCo-Warp model fields MuJoCo C has, of the same size per world
        for f in dataclasses.fields(mw):
            a = getattr(mw, f.name)
            if isinstance(a, wp.array) and hasattr(mm, f.name) and a.ndim >= 1 and a.shape[0] == self.n_worlds:
                if a.size == self.n_worlds * np.asarray(getattr(mm, f.name)).size:
                    self.model_fields.append(f.name)
        self.option_fields = [n for n in self.OPTION_FIELDS if getattr(mw.opt, n, None) is not None and getattr(mw.opt, n).shape[0] == self.n_worlds]
        self.threads = max(1, min(int(threads or len(os.sched_getaffinity(0))), self.n_worlds))
        self.models, self.world_model, self.data = [], None, []
        self._pool = None  # the threads, made at the first step that uses more than one

    def start(self, dt: float) -> None:
        """A run's start: each world's MjData and model from the MuJoCo-Warp Data and model (as the setup left them)."""
        import mujoco

        mm, mw, dw = self.solver.mj_model, self.solver.mjw_model, self.solver.mjw_data
        mv = {n: getattr(mw, n).numpy().reshape(self.n_worlds, -1) for n in self.model_fields}
        ov = {n: getattr(mw.opt, n).numpy().reshape(self.n_worlds, -1) for n in self.option_fields}
        per_world = [n for n, v in (*mv.items(), *ov.items()) if not np.all(v == v[:1])]
        key = np.concatenate([(mv.get(n) if n in mv else ov[n]) for n in per_world], axis=1) if per_world else np.zeros((self.n_worlds, 0))
        uniq, self.world_model = np.unique(key, axis=0, return_inverse=True)
        self.world_model = self.world_model.reshape(-1)
        self.models = []
        for u in range(len(uniq)):
            m = copy.copy(mm)
            w = int(np.flatnonzero(self.world_model == u)[0])
            for n, v in mv.items():
                getattr(m, n)[...] = v[w].reshape(np.shape(getattr(m, n)))
            for n, v in ov.items():
                x = v[w]
                setattr(m.opt, n, x if x.size > 1 else float(x[0]))
            m.opt.timestep = float(dt)
            m.opt.noslip_iterations = int(mw.opt.noslip_iterations)
            self.models.append(m)
        dv = {n: getattr(dw, n).numpy().reshape(self.n_worlds, -1) for n in self.DATA_FIELDS}
        self.data = []
        for w in range(self.n_worlds):
            d = mujoco.MjData(self.models[self.world_model[w]])
            for n, v in dv.items():
                getattr(d, n)[...] = v[w].reshape(np.shape(getattr(d, n)))
            mujoco.mj_forward(self.models[self.world_model[w]], d)
            self.data.append(d)
        self._warned = set()  # the MuJoCo warnings already reported in this run

    #: MuJoCo C warnings that make a world's motion meaningless: a diverged state (MuJoCo resets such a world to its model
    #: pose, which would read as a displacement) or a full arena (contacts / constraint rows dropped)
    WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS", "mjWARN_BADCTRL", "mjWARN_CONTACTFULL", "mjWARN_CNSTRFULL")

    def warned_worlds(self) -> dict[str, list[int]]:
        """The worlds of this run that MuJoCo C warned about so far, per warning (:data:`WARNINGS`)."""
        import mujoco

        out = {}
        for name in self.WARNINGS:
            i = int(getattr(mujoco.mjtWarning, name))
            ws = [w for w, d in enumerate(self.data) if d.warning[i].number > 0]
            if ws:
                out[name] = ws
        return out

    def _warn(self) -> None:
        """One Python warning per kind of MuJoCo C warning and run, naming its worlds (world = grasp * trials + trial)."""
        new = {k: v for k, v in self.warned_worlds().items() if k not in self._warned}
        if new:
            import warnings

            self._warned.update(new)
            warnings.warn("LiftProtocol.engine 'mujoco_c': MuJoCo C warned " + "; ".join(
                f"{k} in world{'s' if len(v) > 1 else ''} {', '.join(map(str, v[:8]))}{' ...' if len(v) > 8 else ''}" for k, v in new.items())
                + " (those trials' motion is not to be trusted; engine='mujoco_warp' runs the same test)", stacklevel=4)

    def step(self, substeps: int) -> None:
        """One control step: the controls and forces of the MuJoCo-Warp Data into every world, ``substeps`` MuJoCo C
        steps, the coordinates and velocities back into the MuJoCo-Warp Data."""
        import mujoco

        dw = self.solver.mjw_data
        ctrl = dw.ctrl.numpy().reshape(self.n_worlds, -1)
        xfrc = dw.xfrc_applied.numpy().reshape(self.n_worlds, -1)

        def worlds(ws):
            for w in ws:
                d = self.data[w]
                d.ctrl[:] = ctrl[w]
                d.xfrc_applied[...] = xfrc[w].reshape(d.xfrc_applied.shape)
                mujoco.mj_step(self.models[self.world_model[w]], d, nstep=int(substeps))

        parts = np.array_split(np.arange(self.n_worlds), self.threads)
        if self.threads == 1:
            worlds(parts[0])
        else:
            if self._pool is None:
                from concurrent.futures import ThreadPoolExecutor

                self._pool = ThreadPoolExecutor(self.threads)
            for f in [self._pool.submit(worlds, ws) for ws in parts]:
                f.result()
        self._warn()
        dw.qpos.assign(np.stack([d.qpos for d in self.data]).astype(np.float32))
        dw.qvel.assign(np.stack([d.qvel for d in self.data]).astype(np.float32))


#: ``LiftProtocol.early_convergence``: the bound 0.5 g^T M^-1 g must be below this fraction of the solver's tolerance (on
#: demo grasps g^T H^-1 g / g^T M^-1 g stayed below 0.77 where rows were active; where none is, H = M and the two sides
#: differ only by the factorizations' rounding, which the margin leaves to MuJoCo-Warp's own test)
BOUND_MARGIN = 0.5


class _EarlyConvergence:
    """``LiftProtocol.early_convergence``: MuJoCo-Warp's Newton solver tests convergence before it rebuilds the Hessian.

    MuJoCo-Warp ends every Newton iteration with the gradient, a rebuild and factorization of H = M + J^T D J and the
    Newton step, and only then tests convergence (``solver._solve_done``); in the lift test most worlds converge in
    their first iteration, so that rebuild -- half of the Hessian work of a substep -- is never used. With the hooks of
    :func:`install_early_convergence_hook`, the iteration's ``_update_gradient`` call first runs the same test with
    g^T M^-1 g (this substep's M, factored apart: its few small blocks cost a fraction of H's rebuild) bounding the
    Newton decrement g^T H^-1 g from above
    (:mod:`bimanwarp.kernels.early_convergence`): the worlds it passes are marked done, as ``_solve_done`` would mark
    them, and the rebuild skips them. Newton solver, elliptic cones (pyramidal ones update H incrementally), not the
    discrete integrator or sleeping; anything else runs as MuJoCo-Warp has it. ``skipped`` counts the rebuilds saved
    (on CUDA, inside the captured graph: read it after a run)."""

    def __init__(self, solver):
        from mujoco_warp._src import smooth, solver as mjs, types as mjt

        from .kernels.early_convergence import mark_converged

        d, m = solver.mjw_data, solver.mjw_model
        # the kernels of every test, resolved once (the model's determinism is fixed at its build)
        self._zero_grad_dot = mjs._update_gradient_zero_grad_dot(False)
        self._grad = mjs._update_gradient_grad(False, bool(m.opt.deterministic & mjt.DeterminismType.ATOMICS))
        self._factor_solve, self._mark = smooth.factor_solve_i, mark_converged
        self.m_inv_grad = wp.zeros((d.nworld, m.nv), dtype=float, device=d.qacc.device)
        # M's factor, our own: MuJoCo-Warp's step skips factoring M (d.qLD) when its Newton solver does not need it
        # (smooth.skip_qacc_smooth), so d.qLD holds the factor of whatever configuration last had one
        self.m_factor, self.m_diag_inv = wp.zeros_like(d.qLD), wp.zeros_like(d.qLDiagInv)
        self.skipped = wp.zeros(1, dtype=int, device=d.qacc.device)
        self.nsolving = None  # the solve's count of unconverged worlds, while one of its iterations runs
        self.last_grad = None
        d._bimanwarp_early_convergence = self  # read by the hooks: MuJoCo-Warp passes this Data down to the iteration

    @staticmethod
    def applies(m) -> bool:
        from mujoco_warp._src import solver as mjs, types as mjt

        return (m.opt.solver == mjt.SolverType.NEWTON and not mjs._use_incremental(m) and m.opt.integrator != mjt.IntegratorType.DISCRETE
                and not (m.opt.enableflags & mjt.EnableBit.SLEEP))

    def test(self, m, d, ctx) -> None:
        """Before the iteration's Hessian rebuild: the worlds already converged marked done."""
        # the gradient and its squared norm by MuJoCo-Warp's own kernels, as its _update_gradient launches them (it runs
        # them again for the worlds left: the same values), so the gradient test reads what _solve_done would
        wp.launch(self._zero_grad_dot, dim=d.nworld, inputs=[d.nefc, ctx.alpha, ctx.done],
                  outputs=[ctx.grad_dot, ctx.newton_decrement, ctx.grad_scale, ctx.search_unchanged])
        wp.launch(self._grad, dim=(d.nworld, m.nv), inputs=[d.qfrc_smooth, d.qfrc_constraint, d.efc.Ma, d.nefc, ctx.done],
                  outputs=[ctx.grad, ctx.grad_dot])
        # this substep's M (d.M, as the Hessian rebuild reads it), factored and solved into our own buffers
        self._factor_solve(m, d, d.M, self.m_factor, self.m_diag_inv, self.m_inv_grad, ctx.grad, store_factor=False)
        self.last_grad = ctx.grad  # (the gradient m_inv_grad solves for: this solve's; read by tests)
        wp.launch(self._mark, dim=d.nworld,
                  inputs=[m.opt.tolerance, ctx.inertia_scale, ctx.grad, ctx.grad_dot, self.m_inv_grad, ctx.improvement, ctx.alpha, m.nv,
                          BOUND_MARGIN],
                  outputs=[ctx.done, d.solver_niter, self.nsolving, self.skipped], device=self.m_inv_grad.device)


#: the MuJoCo-Warp releases whose convergence test (``solver._solve_done``) :class:`_EarlyConvergence` repeats, checked bit
#: for bit (tests/test_validate.py); on any other release ``LiftProtocol.early_convergence`` stays off
EARLY_CONVERGENCE_MUJOCO_WARP = ("4.1.",)


def install_early_convergence_hook() -> bool:
    """Wrap MuJoCo-Warp's ``solver._solver_iteration`` and ``solver._update_gradient`` (both looked up as module globals
    at every call) so that a Data carrying an :class:`_EarlyConvergence` tests convergence before the Hessian rebuild
    of each iteration; any other Data solves as before. Idempotent; returns False on a MuJoCo-Warp release not in
    :data:`EARLY_CONVERGENCE_MUJOCO_WARP` or one that lacks a function or attribute used (the option then stays off)."""
    try:
        from mujoco_warp._src import smooth, solver as mjs, types as mjt
    except ImportError:
        return False
    if not _mujoco_warp_release_in(EARLY_CONVERGENCE_MUJOCO_WARP):
        return False
    need = (callable(getattr(mjs, "_solver_iteration", None)) and callable(getattr(mjs, "_update_gradient", None))
            and callable(getattr(mjs, "_use_incremental", None)) and callable(getattr(smooth, "factor_solve_i", None))
            and callable(getattr(mjs, "_update_gradient_zero_grad_dot", None)) and callable(getattr(mjs, "_update_gradient_grad", None))
            and {"done", "improvement", "alpha", "inertia_scale", "grad", "grad_dot", "newton_decrement", "grad_scale", "search_unchanged"}
            <= set(getattr(mjt.SolverContext, "__dataclass_fields__", {})))
    if not need:
        return False
    if getattr(mjs._solver_iteration, "_bimanwarp_early_convergence", False):
        return True
    iteration, update_gradient = mjs._solver_iteration, mjs._update_gradient

    def _solver_iteration(m, d, ctx, nsolving, compact=False):
        ec = getattr(d, "_bimanwarp_early_convergence", None)  # set only where _EarlyConvergence.applies to the model
        if ec is None or compact:
            return iteration(m, d, ctx, nsolving, compact=compact)
        ec.nsolving = nsolving
        try:
            return iteration(m, d, ctx, nsolving, compact=compact)
        finally:
            ec.nsolving = None

    def _update_gradient(m, d, ctx, compact=False, grad=True):
        ec = getattr(d, "_bimanwarp_early_convergence", None)
        if ec is not None and ec.nsolving is not None:  # inside an iteration (not the solve's initial gradient)
            ec.test(m, d, ctx)
        return update_gradient(m, d, ctx, compact=compact, grad=grad)

    _install_wrappers("_bimanwarp_early_convergence", [(mjs, "_solver_iteration", _solver_iteration), (mjs, "_update_gradient", _update_gradient)])
    return True


#: SolverMuJoCo's parts that ``LiftProtocol.state_sync`` "control" calls apart (its step() calls them every substep)
_SOLVER_PARTS = ("_scoped_mujoco_warp_execution", "_apply_mjc_control", "_update_kinematic_weld_references", "_mujoco_warp_step",
                 "_update_newton_state", "_update_mjc_data")


#: the widest Hessian ``LiftProtocol.hessian`` "one_tile" factors as one tile (MuJoCo-Warp keeps one tile ahead to 64 on some GPUs)
ONE_TILE_NV_MAX = 64


def _one_tile_max(mode: str, nv: int) -> int | None:
    """MuJoCo-Warp's ``H_ONE_TILE_MAX`` for a lift test of ``nv`` degrees of freedom per world under
    ``LiftProtocol.hessian`` (None: MuJoCo-Warp's own)."""
    if mode == "auto":  # one tile on both: 1.06-1.10x on the CPU, 1.05x on an H100 at 1k and at 8k (2026-12-24)
        mode = "one_tile" if nv <= ONE_TILE_NV_MAX else "mujoco_warp"
    if mode == "mujoco_warp":
        return None
    if nv > ONE_TILE_NV_MAX:
        raise BimanwarpError(f"LiftProtocol.hessian 'one_tile': {nv} degrees of freedom per world, more than {ONE_TILE_NV_MAX}")
    import mujoco_warp._src.types as mjw_types

    return max(int(mjw_types.H_ONE_TILE_MAX), int(nv))


def _tf(p, R) -> wp.transform:
    return wp.transform(wp.vec3(*np.asarray(p, dtype=np.float64)), wp.quat(*quat_xyzw_from_matrix(np.asarray(R))))


#: MuJoCo-Warp modules whose Python code (not kernels) calls the ``@wp.func`` ``math.upper_trid_index``
MJW_HOST_INDEX_MODULES = ("mujoco_warp._src.collision_convex", "mujoco_warp._src.collision_primitive")


def fast_mujoco_warp_host_index() -> int:
    """Point MuJoCo-Warp's Python-scope calls of ``upper_trid_index`` at its plain Python body.

    MuJoCo-Warp (3.17) calls that ``@wp.func`` from Python in every substep -- 71 times in
    ``convex_narrowphase`` and 12 in ``primitive_narrowphase`` for our scenes -- and each call
    goes through Warp's overload matching (~150 us each on a 2-core x86 CPU): rebound, a one-grasp
    lift test on Warp CPU runs 30.5 -> 21.7 ms per substep (1.4x; paired runs). On CUDA the step is
    a captured graph, whose Python runs once at capture, so nothing changes there. Both modules
    use the name in Python only (no kernel of theirs refers to it), so rebinding their module
    global to ``Function.func`` -- the same integer arithmetic -- leaves every kernel and result
    as it was (tested: the same final poses bit for bit). Applied only where the name is still the
    Warp function and its Python body agrees with it on every geom-type pair; returns the number of
    modules rebound (idempotent)."""
    import importlib

    n = 0
    for name in MJW_HOST_INDEX_MODULES:
        try:
            mod = importlib.import_module(name)
        except ImportError:  # another MuJoCo-Warp layout: leave it alone
            continue
        f = getattr(mod, "upper_trid_index", None)
        body = getattr(f, "func", None)
        if type(f).__name__ != "Function" or not callable(body):
            continue  # already rebound, or not the Warp function this was written for
        k = len(mod.GeomType) if hasattr(mod, "GeomType") else 0
        if k and all(body(k, i, j) == f(k, i, j) for i in range(k) for j in range(k)):
            mod.upper_trid_index = body
            n += 1
    return n


#: m: the unused worlds of a lift test (a partly filled chunk, the screen's companion past its re-runs) simulate the last
#: grasp with both hands raised by this much, and without gravity or external force: the object stays at the origin,
#: out of their reach, so those worlds have no contact with the object and fewer constraint rows (the hands' joint
#: limits and their own links' contacts are left)
PARKED_HANDS_OFFSET = 100.0


class LiftTest:
    """The paper's lift test for up to ``n_grasps`` grasps of one object: one Newton model of
    ``6 n_grasps`` worlds and its MuJoCo-Warp solver, built once and reused by :meth:`run`.

    ``hands=None`` builds worlds with the object alone (a free-fall check of the per-world gravity).
    """

    def __init__(self, obj, hands: HandPair | None, n_grasps: int, cfg: ValidationConfig = DEFAULT_VALIDATION,
                 device: str | None = None, parts=None):
        import newton

        self.newton = newton
        self.device = resolve_device(device if device is not None else (hands.device if hands is not None else None))
        # screen_substeps "auto": 5 on CUDA for 1,000 grasps or more, else off
        cfg = cfg.on_device(wp.get_device(self.device).is_cuda, n_grasps)
        self.obj, self.hands, self.cfg = obj, hands, cfg
        lift = self.lift = cfg.lift
        self.n_trials = len(lift.directions)
        if n_grasps < 1:
            raise BimanwarpError(f"n_grasps must be >= 1, got {n_grasps}")
        check_contact_settings(lift)
        if lift.engine == "mujoco_c" and wp.get_device(self.device).is_cuda:
            raise BimanwarpError("LiftProtocol.engine 'mujoco_c' runs on the CPU (MuJoCo C); use device='cpu', or "
                                 "engine='mujoco_warp' on CUDA")
        self.n_grasps = int(n_grasps)
        self.n_worlds = self.n_grasps * self.n_trials
        self.parts = parts if parts is not None else convex_decomposition(obj, cfg.decomposition)
        t0 = time.perf_counter()
        tb = newton.ModelBuilder()
        self.hand_joint_coords: list[np.ndarray] = []  # per hand: coordinate index of spec joint j (template)
        self.root_joints: list[int] = []
        if hands is not None:
            inert = hand_inertials(hands.spec)
            for h, (model, group) in enumerate(zip(hands.hands, (-2, -3))):
                self._add_hand(tb, model.spec, inert if h == 0 else inert.mirrored(), group, model.side, park_x=(1 - 2 * h) * TEMPLATE_PARK_X)
        self._add_object(tb)
        self.template_joints = tb.joint_count
        self.template_coords = tb.joint_coord_count
        self.template_bodies = tb.body_count
        builder = newton.ModelBuilder()
        builder.replicate(tb, self.n_worlds)
        self.model = builder.finalize(device=self.device)
        m = self.model
        self._gravity = np.asarray(lift.directions, dtype=np.float32) * lift.gravity  # (T, 3): trial t's gravity
        self._world_trial = np.tile(np.arange(self.n_trials), self.n_grasps)  # the trial each world runs (run(trials=...) packs others)
        m.set_gravity(self._gravity[self._world_trial])
        if not np.array_equal(m.joint_world.numpy(), np.repeat(np.arange(self.n_worlds), self.template_joints)):
            raise BimanwarpError("internal: replicated joints are not laid out world by world")
        newton_contacts = lift.contacts == "newton"
        fast_mujoco_warp_host_index()
        # LiftProtocol.deterministic: MuJoCo-Warp's (and Newton's contacts') run-to-run determinism on CUDA
        det = wp.DeterministicMode.RUN_TO_RUN if lift.deterministic else wp.DeterministicMode.NOT_GUARANTEED
        self._one_tile_max = _one_tile_max(lift.hessian, m.joint_dof_count // self.n_worlds)
        with self.hessian_tiling():
            self.solver = newton.solvers.SolverMuJoCo(
                m, use_mujoco_cpu=False, nconmax=lift.nconmax, njmax=lift.njmax, cone=lift.cone,
                impratio=lift.impratio, iterations=lift.iterations, ls_iterations=lift.ls_iterations, integrator=lift.integrator,
                solver=lift.solver, tolerance=lift.tolerance, ls_tolerance=lift.ls_tolerance, ccd_iterations=lift.ccd_iterations,
                jacobian=lift.jacobian, use_mujoco_contacts=not newton_contacts, enable_multiccd=bool(lift.multiccd),
                deterministic=det,
            )
        # noslip (MuJoCo's option, not a Newton argument): read by every solve on the model
        self.solver.mjw_model.opt.noslip_iterations = int(lift.noslip_iterations)
        if lift.contact_timeconst is not None:  # every geom's (and so every contact's) solref time constant, all worlds
            sr = self.solver.mjw_model.geom_solref
            a = sr.numpy()
            a[..., 0] = float(lift.contact_timeconst)
            sr.assign(a)
        # contacts="mujoco" with collide_every K > 1: MuJoCo-Warp's own contacts, detected every K substeps, refreshed between
        self._reuse = None
        if not newton_contacts and lift.collision_period > 1:
            if not install_contact_reuse_hook():
                raise BimanwarpError("LiftProtocol.collide_every > 1 with contacts='mujoco' needs MuJoCo-Warp's "
                                     "collision_driver.collision (not found in this MuJoCo-Warp); use collide_every=1")
            self._reuse = _ContactReuse(self.solver, lift.contact_gap)
        # LiftProtocol.early_convergence: the Newton solver's convergence test before its Hessian rebuild (the same iterations)
        self._early = None
        if lift.early_convergence and _EarlyConvergence.applies(self.solver.mjw_model) and install_early_convergence_hook():
            self._early = _EarlyConvergence(self.solver)
        # LiftProtocol.kept_scratch: MuJoCo-Warp's collision and solver contexts built once for this Data, not at every call
        self._kept = _KeptScratch(self.solver) if lift.kept_scratch and install_kept_scratch_hook() else None
        # contacts="newton": Newton's pipeline, its contact pool sized as the solver's (nconmax per world, shared)
        self.pipeline = self.contacts = self._ncontact_peak = None
        if newton_contacts:
            # verify_buffers off: its per-pass overflow print is the peak check's job (run() + validate's rebuild)
            self.pipeline = newton.CollisionPipeline(m, broad_phase=lift.broad_phase, rigid_contact_max=lift.nconmax * self.n_worlds,
                                                     verify_buffers=False, deterministic=det)
            self.contacts = self.pipeline.contacts()
            self._ncontact_peak = wp.zeros(1, dtype=int, device=self.device)  # most contacts of any pass
        # contacts or constraint rows beyond the capacities are dropped silently by the solver;
        # run() reads its per-world overflow bits instead and validate() rebuilds bigger, so the
        # solver's own per-substep warning print is muted for these bits, and for the iteration limits (counted instead)
        self.solver.mjw_model.opt.warn_overflow = int(self.solver.mjw_model.opt.warn_overflow) & ~(CAPACITY_OVERFLOW | SOLVER_LIMIT)
        self._overflow = wp.zeros(self.n_worlds, dtype=int, device=self.device)  # OR of every substep's bits
        # LiftProtocol.state_sync "control": MuJoCo-Warp's Data carries the state through the substeps (SolverMuJoCo's
        # push / step / pull parts called apart; its step() does all three every substep)
        self.native_substeps = lift.state_sync == "control" and not newton_contacts
        if self.native_substeps and not all(callable(getattr(self.solver, f, None)) for f in _SOLVER_PARTS):
            import warnings

            warnings.warn("LiftProtocol.state_sync='control' needs SolverMuJoCo's " + ", ".join(_SOLVER_PARTS)
                          + " (not in this Newton): stepping through SolverMuJoCo.step every substep", stacklevel=2)
            self.native_substeps = False
        # LiftProtocol.engine "mujoco_c": MuJoCo C steps every world (the CPU only: checked before the build)
        self._mjc = None
        if lift.engine == "mujoco_c":
            if not self.native_substeps:
                raise BimanwarpError("LiftProtocol.engine 'mujoco_c' needs SolverMuJoCo's " + ", ".join(_SOLVER_PARTS) + " (not in this Newton)")
            self._mjc = _MujocoC(self.solver, self.n_worlds)
        self.state_0, self.state_1 = m.state(), m.state()
        self.control = m.control()
        # strict protocol: per-world external force on the object (State.body_f -> xfrc_applied)
        self.force_per_kg = float(getattr(lift, "force_per_kg", 0.0))
        self.settle_steps = int(getattr(lift, "settle_steps", 0))
        self._force = None
        if self.force_per_kg > 0:
            self._force = wp.array(self._force_array(self._world_trial), dtype=wp.spatial_vector, device=self.device)
        self.build_seconds = time.perf_counter() - t0
        self._graphs = {}  # substeps -> the captured CUDA graph of one control step
        self._use_graph = True
        self._companion = None  # the smaller model of the screen's re-runs (companion())
        self.park_unused = bool(lift.park_unused)  # LiftProtocol.park_unused: a run's unused worlds with their hands parked away
        self._stream = None  # the CUDA stream run_together launches this test's control steps on (made at its first use)

    @contextmanager
    def hessian_tiling(self):
        """The scope of every MuJoCo-Warp call on this test's model (its build, :meth:`run`, a control step):
        MuJoCo-Warp reads its one-tile limit (``H_ONE_TILE_MAX``, a module constant) when it sizes the model and when it
        launches (or captures) a solve, so ``LiftProtocol.hessian`` "one_tile" raises it to this model's degrees of
        freedom here and puts MuJoCo-Warp's own value back after (other models in the process keep theirs). A direct
        call into ``self.solver`` / MuJoCo-Warp on this model goes inside it too."""
        if self._one_tile_max is None:
            yield
            return
        import mujoco_warp._src.types as mjw_types

        saved = mjw_types.H_ONE_TILE_MAX
        mjw_types.H_ONE_TILE_MAX = self._one_tile_max
        try:
            yield
        finally:
            mjw_types.H_ONE_TILE_MAX = saved

    def _force_array(self, world_trial: np.ndarray) -> np.ndarray:
        """(worlds x bodies, 6) external wrenches of the strict protocol: the object pushed along its world's trial direction
        (a parked world, trial -1: none)."""
        f = np.zeros((self.n_worlds, self.template_bodies, 6), dtype=np.float32)
        run = world_trial >= 0
        f[run, self.object_body, :3] = np.asarray(self.lift.directions, dtype=np.float64)[world_trial[run]] * (self.force_per_kg * self.object_mass)
        return f.reshape(-1, 6)

    def _set_world_trials(self, world_trial: np.ndarray) -> None:
        """Give every world its trial's gravity (and strict force direction) where the map changed; a parked world
        (trial -1, ``park_unused``) gets neither."""
        if np.array_equal(world_trial, self._world_trial):
            return
        self._world_trial = world_trial.copy()
        run = world_trial >= 0
        g = np.zeros((len(world_trial), 3), dtype=np.float32)
        g[run] = self._gravity[world_trial[run]]
        self.model.set_gravity(g)
        self.solver.notify_model_changed(self.newton.ModelFlags.MODEL_PROPERTIES)
        if self._force is not None:
            self._force.assign(self._force_array(world_trial))

    def companion(self, need: int | None = None) -> "LiftTest":
        """The model that re-runs the trials a screen flags (``LiftProtocol.screen_substeps``): this object and
        configuration, at most ``screen_capacity`` x the worlds (at least one grasp's), built on first use and kept.
        ``need``: the trials to re-run; the model is then only as big as they need (a CPU runs every world, idle or
        not) and grows toward that bound where a later chunk needs more. None: the bound (a benchmark's prebuilt one)."""
        cap = max(1, int(np.ceil(self.n_grasps * self.lift.screen_capacity)))
        c = self._companion
        if c is None or (c.n_grasps < cap and need is not None and c.n_worlds < need):
            n = cap if need is None else min(cap, max(1, -(-int(need) // self.n_trials)))
            c = self._companion = LiftTest(self.obj, self.hands, n, self.cfg, device=self.device, parts=self.parts)
        return c

    # -- model construction
    def _shape_cfg(self, group: int):
        # Newton detects a pair within the sum of its two shapes' gaps: half the gap each
        gap = 0.5 * self.lift.contact_gap if self.lift.contacts == "newton" else 0.0
        return self.newton.ModelBuilder.ShapeConfig(mu=self.lift.friction, density=0.0, collision_group=group, margin=0.0, gap=gap)

    def _add_hand(self, tb, spec: HandSpec, inert: HandInertials, group: int, label: str, park_x: float = 0.0) -> None:
        newton, lift = self.newton, self.lift
        # Kd inside the drive (MuJoCo kv, clamped with P) or as the joint's viscous damping (LiftProtocol.damping)
        drive_kd, joint_damping = (lift.kd, 0.0) if lift.damping == "drive" else (0.0, lift.kd)
        R, t = fk_numpy(spec, np.zeros(spec.n_joints))
        park = np.array([park_x, 0.0, 0.0])  # the template's root pose; run() sets every world's own
        links = [
            tb.add_link(xform=_tf(t[k] + park, R[k]), mass=float(inert.mass[k]), com=wp.vec3(*inert.com[k]),
                        inertia=wp.mat33(*inert.inertia[k].ravel()), lock_inertia=True, label=f"{label}/{spec.body_names[k]}")
            for k in range(spec.n_bodies)
        ]
        joints = []
        coords = np.zeros(spec.n_joints, dtype=np.int64)
        for k in range(spec.n_bodies):
            p = int(spec.body_parent[k])
            if p < 0:
                self.root_joints.append(tb.joint_count)
                joints.append(tb.add_joint_fixed(-1, links[k], parent_xform=_tf(park, np.eye(3)), label=f"{label}/root"))
                continue
            j = int(spec.body_joint[k])
            a = spec.joint_pos[k]
            X_p = _tf(spec.body_pos[k], quat_to_matrix(spec.body_quat[k])) * wp.transform(wp.vec3(*a), wp.quat_identity())
            if j < 0:
                joints.append(tb.add_joint_fixed(links[p], links[k], parent_xform=X_p, child_xform=wp.transform(wp.vec3(*a), wp.quat_identity())))
                continue
            coords[j] = tb.joint_coord_count
            joints.append(tb.add_joint_revolute(
                links[p], links[k], parent_xform=X_p, child_xform=wp.transform(wp.vec3(*a), wp.quat_identity()),
                axis=wp.vec3(*spec.joint_axis[k]), limit_lower=float(spec.joint_lower[j]), limit_upper=float(spec.joint_upper[j]),
                target_ke=lift.kp, target_kd=drive_kd, effort_limit=lift.torque_limit, armature=lift.armature,
                damping=joint_damping, friction=0.0, actuator_mode=newton.JointTargetMode.POSITION, label=f"{label}/{spec.joint_names[j]}",
            ))
        scfg = self._shape_cfg(group)
        for g in spec.collision:
            xf = wp.transform(wp.vec3(*g["pos"]), wp.quat(*quat_xyzw_from_matrix(quat_to_matrix(g["quat"]))))
            s = g["size"]
            if g["type"] == "capsule":
                tb.add_shape_capsule(links[g["body"]], xform=xf, radius=float(s[0]), half_height=float(s[1]), cfg=scfg, label=f"{label}/{g['name']}")
            else:
                tb.add_shape_box(links[g["body"]], xform=xf, hx=float(s[0]), hy=float(s[1]), hz=float(s[2]), cfg=scfg, label=f"{label}/{g['name']}")
        tb.add_articulation(joints, label=label)
        self.hand_joint_coords.append(coords)

    def _add_object(self, tb) -> None:
        newton, obj = self.newton, self.obj
        self.object_mass = float(self.lift.density * obj.volume)
        inertia = obj.inertia / obj.density * self.lift.density  # trimesh's tensor scales with density
        self.object_joint = tb.joint_count
        self.object_body = tb.add_body(mass=self.object_mass, com=wp.vec3(0.0, 0.0, 0.0), inertia=wp.mat33(*inertia.ravel()),
                                       lock_inertia=True, label="object")
        scfg = self._shape_cfg(-1)
        for i, (v, f) in enumerate(self.parts):
            hv = self.lift.hull_vertices if self.lift.hull_vertices > 0 else max(len(v), 4)
            mesh = newton.Mesh(np.asarray(v, np.float32), np.asarray(f, np.int32).ravel(), compute_inertia=False, maxhullvert=int(hv))
            tb.add_shape_convex_hull(self.object_body, mesh=mesh, cfg=scfg, label=f"object/part{i}")

    # -- running
    def _world_setup(self, pose: np.ndarray, targets: np.ndarray | None, worlds_b: np.ndarray):
        """Per-world joint frames, initial joint coordinates and PD targets (numpy -> device); world w runs grasp
        ``worlds_b[w]``. The worlds past them copy the last one with both hands raised by :data:`PARKED_HANDS_OFFSET`
        (``park_unused``): no contact with the object, so fewer constraint rows and less solver work; their results
        are ignored."""
        m, W = self.model, len(worlds_b)
        Jt, Ct = self.template_joints, self.template_coords
        Xp = m.joint_X_p.numpy().reshape(self.n_worlds, Jt, 7)
        q0 = m.joint_q.numpy().reshape(self.n_worlds, Ct)
        q0[:] = 0.0
        oc = m.joint_q_start.numpy()[self.object_joint]
        q0[:, oc + 6] = 1.0  # object at the origin of the object frame, identity rotation (x, y, z, w)
        if self.hands is not None:
            hp = self.hands
            p = pose.reshape(len(pose), 2, hp.hand_dim).astype(np.float64)
            tgt = p[:, :, 9:] if targets is None else targets
            for h in range(2):
                R = matrix_from_rot6d(p[:, h, 3:9])
                tf = np.concatenate([p[:, h, :3], quat_xyzw_from_matrix(R)], axis=1)
                Xp[:W, self.root_joints[h]] = tf[worlds_b]
                cols = self.hand_joint_coords[h]
                q0[:W, cols] = p[worlds_b, h, 9:]
                self._targets[:W, cols] = tgt[worlds_b, h]
            if W < self.n_worlds:  # unused worlds: the last one's grasp, both hands parked away from the object (results ignored)
                Xp[W:], q0[W:], self._targets[W:] = Xp[W - 1], q0[W - 1], self._targets[W - 1]
                if self.park_unused:
                    for h in range(2):
                        Xp[W:, self.root_joints[h], 2] += PARKED_HANDS_OFFSET
        m.joint_X_p.assign(Xp.reshape(-1, 7))
        m.joint_q.assign(q0.ravel())
        m.joint_qd.zero_()
        self.control.joint_target_q.assign(self._targets.ravel())
        # target ramp (LiftProtocol.target_ramp): from the grasp's joint values (= q0 on the hand
        # joints; the object's coordinates have no drive) to the targets just assigned
        self._ramp = None
        if targets is not None and self.lift.target_ramp > 0 and self.hands is not None:
            start = self._targets.copy()
            for h in range(2):
                cols = self.hand_joint_coords[h]
                start[:, cols] = q0[:, cols]
            self._ramp = (wp.array(start.ravel(), dtype=float, device=self.device), wp.array(self._targets.ravel(), dtype=float, device=self.device))
        self.solver.notify_model_changed(self.newton.ModelFlags.JOINT_PROPERTIES)

    def _simulate_control_step(self, lift: LiftProtocol) -> None:
        """One control step (inside :meth:`hessian_tiling`, as :meth:`run` calls it)."""
        if self.native_substeps:
            return self._native_control_step(lift)
        dt = lift.dt
        for k in range(lift.substeps):
            detect = k % lift.collision_period == 0
            if self._reuse is not None:
                self._reuse.detect = detect
            if self.pipeline is not None and detect:
                self.pipeline.collide(self.state_0, self.contacts)
                wp.launch(_peak, dim=1, inputs=[self.contacts.rigid_contact_count], outputs=[self._ncontact_peak], device=self.device)
            self.solver.step(self.state_0, self.state_1, self.control, self.contacts, dt)
            # the solver clears its overflow bits before every step: keep them for the whole run
            wp.launch(_or_into, dim=self.n_worlds, inputs=[self.solver.mjw_data.overflow], outputs=[self._overflow], device=self.device)
            self.state_0, self.state_1 = self.state_1, self.state_0

    def _native_control_step(self, lift: LiftProtocol) -> None:
        """One control step with MuJoCo-Warp's Data carrying the state (``LiftProtocol.state_sync`` "control"): the PD
        targets and ``body_f`` into ``ctrl`` / ``xfrc_applied`` once, ``substeps`` MuJoCo-Warp steps, their overflow bits
        kept, then the state back into ``state_0`` in place (coordinates, forward kinematics). The time step and the
        initial state went in at the start of the run (:meth:`_push_state`)."""
        s, d = self.solver, self.solver.mjw_data
        with wp.ScopedDevice(self.device), s._scoped_mujoco_warp_execution():  # as SolverMuJoCo.step
            s._apply_mjc_control(self.model, self.state_0, self.control, d)
            # as step() does before each step (once per control step here): re-centres the active kinematic welds -- none in
            # the lift test (Newton reserves an inactive one on the object's free root for a switch to kinematic)
            s._update_kinematic_weld_references()
            if self._mjc is not None:  # LiftProtocol.engine "mujoco_c"
                self._mjc.step(lift.substeps)
            else:
                for k in range(lift.substeps):
                    if self._reuse is not None:
                        self._reuse.detect = k % lift.collision_period == 0
                    s._mujoco_warp_step()
            wp.launch(_or_into, dim=self.n_worlds, inputs=[d.overflow], outputs=[self._overflow], device=self.device)
            d.overflow.zero_()
            s._update_newton_state(self.model, self.state_0, d, state_prev=self.state_0)

    def _push_state(self, lift: LiftProtocol) -> None:
        """Start of a run with ``native_substeps``: this run's time step and ``state_0`` (just reset) into MuJoCo-Warp's Data."""
        s = self.solver
        with wp.ScopedDevice(self.device), s._scoped_mujoco_warp_execution():
            s._update_mjc_data(s.mjw_data, self.model, self.state_0)
            s.mjw_model.opt.timestep.fill_(lift.dt)
            s.mjw_data.overflow.zero_()
        if self._mjc is not None:  # every world's MuJoCo C data from this state
            self._mjc.start(lift.dt)

    def run(self, grasps=None, targets: np.ndarray | None = None, steps: int | None = None, record=None,
            settle_steps: int | None = None, trials: np.ndarray | None = None, substeps: int | None = None) -> dict:
        """Simulate ``steps`` control steps (default: the protocol's 120) for up to ``n_grasps`` grasps.

        Strict protocol (``force_per_kg`` > 0): ``settle_steps`` control steps (default: the
        protocol's 15) without external force come first, then ``steps`` with the force; the
        output adds ``settle_displacement`` / ``settle_rotation`` (B, 6) at the end of the settle
        phase (one host sync at the phase switch) and the totals count from t = 0.

        ``targets`` (B, 2, J): PD targets instead of the grasp's joint values (finger closing).
        Returns ``displacement`` (B, 6) m, ``rotation`` (B, 6) rad, ``final_q`` (B, 6, 7) object
        poses, ``seconds`` (wall time of the simulation) and, with ``record`` (a sequence of grasp
        indices), ``trajectory`` (steps + 1, len(record), 6, bodies per world, 7): every body's
        pose (p, quat x y z w) at the start and after every control step in those grasps' six
        worlds, bodies in the order of ``body_labels`` (right hand, left hand, object); recording
        syncs with the host once per control step (settle steps included).

        ``trials`` (B, T) bool: simulate only these trials, packed into the worlds in row-major order (B may then
        exceed ``n_grasps``; at most ``n_worlds`` trials); the others come back NaN (``overflow`` 0, ``solver_limit``
        False). ``substeps``: this run's physics substeps per control step instead of the protocol's (the screen).
        """
        with self.hessian_tiling():  # (LiftProtocol.hessian) the reset, the model updates and every step
            return self._run(grasps, targets, steps, record, settle_steps, trials, substeps)

    def _run(self, grasps, targets, steps, record, settle_steps, trials, substeps) -> dict:
        run = self._run_stages(grasps, targets, steps, record, settle_steps, trials, substeps)
        next(run)  # the worlds set up
        next(run)  # the control steps run (on CUDA: launched)
        return _last_stage(run)

    def _run_stages(self, grasps, targets, steps, record, settle_steps, trials, substeps, pause_at: int | None = None):
        """:meth:`run` in three stages, a generator: the worlds' setup, up to its first ``yield``; the control steps,
        up to the second; the results, returned. :func:`run_together` interleaves several tests' stages.
        ``pause_at`` K (0 < K < the steps; the strict protocol's settle steps count): one more ``yield`` after K control
        steps, which hands back the (B, T) displacements (m) and turns (rad) so far (a host sync; NaN for trials not
        run): ``LiftProtocol.screen_early_step``."""
        m, T = self.model, self.n_trials
        if self.hands is not None:
            pose = _pose_array(grasps, self.hands)
        else:
            pose = np.zeros((self.n_grasps if grasps is None else len(np.atleast_2d(grasps)), 0), np.float32)
        B = len(pose)
        if trials is None:
            if not 1 <= B <= self.n_grasps:
                raise BimanwarpError(f"this LiftTest holds 1..{self.n_grasps} grasps, got {B}")
            worlds_b, worlds_t = np.repeat(np.arange(B), T), np.tile(np.arange(T), B)
        else:
            trials = np.asarray(trials, dtype=bool)
            if trials.shape != (B, T) or not 1 <= int(trials.sum()) <= self.n_worlds:
                raise BimanwarpError(f"trials: a ({B}, {T}) mask of 1..{self.n_worlds} trials, got shape {trials.shape}, {int(trials.sum())} set")
            if record is not None:
                raise BimanwarpError("record needs every trial of its grasps (trials=None)")
            worlds_b, worlds_t = np.nonzero(trials)
        W = len(worlds_b)
        lift = self.lift if substeps is None or substeps == self.lift.substeps else replace(self.lift, substeps=int(substeps))
        if not hasattr(self, "_targets"):
            self._targets = m.joint_target_q.numpy().reshape(self.n_worlds, -1).copy()
        # the worlds past the W: parked (no gravity, no force, the hands raised: _world_setup), else their own trial's gravity
        world_trial = np.tile(np.arange(T), self.n_grasps)
        world_trial[:W] = worlds_t
        if self.park_unused and self.hands is not None:
            world_trial[W:] = -1
        self._set_world_trials(world_trial)
        self._world_setup(pose, targets, worlds_b)
        steps = lift.steps if steps is None else int(steps)
        settle = 0 if self._force is None else (self.settle_steps if settle_steps is None else int(settle_steps))
        for st in (self.state_0, self.state_1):  # no external force before the force phase
            st.body_f.zero_()
        self.solver.reset(self.state_0)
        self._overflow.zero_()
        if self._ncontact_peak is not None:
            self._ncontact_peak.zero_()
        self.newton.eval_fk(m, m.joint_q, m.joint_qd, self.state_0)
        if self.native_substeps:
            self._push_state(lift)
        obj_idx = np.arange(self.n_worlds) * self.template_bodies + self.object_body
        if record is not None:
            rec = np.asarray(record, dtype=np.int64).reshape(-1)
            if rec.size and (rec.min() < 0 or rec.max() >= B):
                raise BimanwarpError(f"record: grasp indices must be in [0, {B}), got {rec.tolist()}")
            nbw = self.template_bodies
            rec_worlds = (rec[:, None] * T + np.arange(T)[None]).ravel()

            def snapshot():
                return self.state_0.body_q.numpy().reshape(self.n_worlds, nbw, 7)[rec_worlds].reshape(len(rec), T, nbw, 7)

            traj = [snapshot()]
        start = self.state_0.body_q.numpy()[obj_idx]

        def per_trial(x, fill):  # world values -> (B, T, ...), trials not run = fill
            out = np.full((B, T) + x.shape[1:], fill, dtype=x.dtype)
            out[worlds_b, worlds_t] = x[:W]
            return out

        def moved(q):
            disp = np.linalg.norm(q[:, :3] - start[:, :3], axis=1)
            rot = 2 * np.arccos(np.abs(np.sum(q[:, 3:] * start[:, 3:], axis=1)).clip(0, 1))
            return per_trial(disp, np.nan), per_trial(rot, np.nan)

        if pause_at is not None and not 0 < pause_at < settle + steps:
            raise BimanwarpError(f"pause_at: a control step in 1..{settle + steps - 1}, got {pause_at}")
        yield
        t0 = time.perf_counter()
        # CUDA: one control step is captured once as a graph and replayed; no host sync in the loop (stepping through
        # SolverMuJoCo.step, state_sync "substep", needs an even number of substeps: the state buffers back in place).
        use_graph = wp.get_device(self.device).is_cuda and (self.native_substeps or lift.substeps % 2 == 0) and self._use_graph
        graph = self._graphs.get(lift.substeps)
        mid = None
        ramp_steps = 0 if self._ramp is None else max(1, int(round(self.lift.target_ramp * self.lift.control_hz)))
        for i in range(settle + steps):
            if i == pause_at:  # (screen_early_step) the displacements so far: the caller may start a companion pass
                yield moved(self.state_0.body_q.numpy()[obj_idx])
            if i < ramp_steps:  # outside the captured graph, which reads the same target buffer
                wp.launch(_lerp, dim=self.control.joint_target_q.shape[0], inputs=[self._ramp[0], self._ramp[1], (i + 1) / ramp_steps],
                          outputs=[self.control.joint_target_q], device=self.device)
            if self._force is not None and i == settle:  # force phase: same buffers, graph unaffected
                if settle > 0:
                    mid = self.state_0.body_q.numpy()[obj_idx]
                wp.copy(self.state_0.body_f, self._force)
                wp.copy(self.state_1.body_f, self._force)
            if use_graph and graph is not None:
                wp.capture_launch(graph)
            elif use_graph and i > 0:  # step 0 ran eagerly and loaded every module
                s0, s1 = self.state_0, self.state_1
                try:
                    with wp.ScopedCapture(device=self.device) as cap:
                        self._simulate_control_step(lift)
                except Exception as e:  # run without a graph rather than fail
                    import warnings

                    hint = ""
                    if self.lift.deterministic:  # seen on an H100 at 6,000 worlds (2026-12-24): a 7.5 GB sort workspace
                        hint = (f" LiftProtocol.deterministic at {self.n_worlds} worlds: under capture, Warp's deterministic mode "
                                "sizes its buffers for the worst case; a smaller LiftProtocol.max_worlds (fewer grasps per model) "
                                "or deterministic=False keeps the graph")
                    warnings.warn(f"CUDA graph capture failed ({e}); stepping the lift test without a graph, much slower.{hint}", stacklevel=2)
                    self.state_0, self.state_1 = s0, s1
                    use_graph = self._use_graph = False
                    self._simulate_control_step(lift)
                else:
                    graph = self._graphs[lift.substeps] = cap.graph
                    wp.capture_launch(graph)
            else:
                self._simulate_control_step(lift)
            if record is not None:
                traj.append(snapshot())
        yield
        final = self.state_0.body_q.numpy()[obj_idx]
        wp.synchronize_device(self.device)
        seconds = time.perf_counter() - t0
        disp, rot = moved(final)
        bits = per_trial(self._overflow.numpy(), 0)
        overflow = bits & CAPACITY_OVERFLOW
        if self._ncontact_peak is not None and int(self._ncontact_peak.numpy()[0]) > self.lift.nconmax * self.n_worlds:
            overflow |= NEWTON_CONTACT_OVERFLOW  # the shared pool filled: any world may have lost contacts
        out = {
            "displacement": disp, "rotation": rot,
            "final_q": per_trial(final, np.nan), "seconds": seconds, "steps": steps, "overflow": overflow,
            "solver_limit": (bits & SOLVER_LIMIT) != 0,  # (B, T): some solve of that world stopped at an iteration limit
        }
        if self._force is not None:
            out["settle_steps"] = settle
            out["settle_displacement"], out["settle_rotation"] = moved(mid if mid is not None else start)
        if record is not None:
            out["trajectory"] = np.stack(traj)
            out["body_labels"] = list(self.model.body_label[: self.template_bodies])
        return out


def _last_stage(run) -> dict:
    """The result a :meth:`LiftTest._run_stages` generator returns from its last stage."""
    try:
        next(run)
    except StopIteration as done:
        return done.value
    raise RuntimeError("internal: LiftTest._run_stages has more stages than run() drives")


def run_together(runs: list) -> list[dict]:
    """Several :meth:`LiftTest.run` calls, ``[(test, keyword arguments), ...]``, with the same results as one after
    another. On CUDA, where every test has its control step captured as a graph already and none records motion or
    pushes the strict protocol's force (both read the host mid-run), all the worlds are set up first, then each test's
    control steps are launched on a CUDA stream of its own, and the GPU runs them side by side: a small run, bound by
    kernel launches rather than by its worlds (the screen's companion), hides behind a big one (a test smaller than
    the largest gets a high-priority stream, kept for its next runs). Each result's ``seconds`` is then the wall time of
    them all, and ``side_by_side`` True. Elsewhere the runs go one after another.

    A run already under way: keyword arguments ``_stages`` (its :meth:`LiftTest._run_stages` generator, past its
    setup and any pause) and ``substeps`` (its substeps, None for the protocol's); it goes on from there, and its
    ``seconds`` stay its own (from its first control step)."""
    def concurrent(lt, kw) -> bool:
        sub = kw.get("substeps") or lt.lift.substeps
        return (wp.get_device(lt.device).is_cuda and lt._use_graph and lt._graphs.get(sub) is not None
                and kw.get("record") is None and lt._force is None)

    names = ("grasps", "targets", "steps", "record", "settle_steps", "trials", "substeps")
    if len(runs) < 2 or not all(concurrent(lt, kw) for lt, kw in runs):
        out = []
        for lt, kw in runs:
            if "_stages" in kw:
                with lt.hessian_tiling():
                    next(kw["_stages"])
                    out.append(_last_stage(kw["_stages"]))
            else:
                out.append(lt.run(**kw))
        return out
    stages = []
    for lt, kw in runs:
        if "_stages" in kw:
            st = kw["_stages"]
        else:
            with lt.hessian_tiling():
                st = lt._run_stages(*(kw.get(k) for k in names))
                next(st)  # set up, on the device's stream
        stages.append(st)
    wp.synchronize_device(runs[0][0].device)
    t0 = time.perf_counter()
    most = max(lt.n_worlds for lt, _ in runs)
    for (lt, _), st in zip(runs, stages):
        if lt._stream is None:  # a smaller run (the companion) on a high-priority stream: its short kernels go first
            # (a captured graph launched into a stream takes that stream's priority)
            lt._stream = wp.Stream(lt.device, priority=-1 if lt.n_worlds < most else 0)
        with lt.hessian_tiling(), wp.ScopedStream(lt._stream):
            next(st)  # its control steps launched on its own stream (no host sync: graph launches only)
    wp.synchronize_device(runs[0][0].device)
    seconds = time.perf_counter() - t0
    out = []
    for (lt, kw), st in zip(runs, stages):
        with lt.hessian_tiling():
            out.append(_last_stage(st))
        if "_stages" not in kw:
            out[-1].update(seconds=seconds)  # the wall time of them all, in each
        out[-1].update(side_by_side=True)
    return out


#: :meth:`LiftTest.run`'s outputs with one row per grasp (what a re-run of some grasps replaces)
_PER_GRASP_KEYS = ("displacement", "rotation", "final_q", "overflow", "solver_limit", "settle_displacement", "settle_rotation")


def _run_with_capacity(lift_test: LiftTest, part, targets, rebuilds: int = 0, *, base_nconmax: int | None = None,
                       trials: np.ndarray | None = None, first: dict | None = None, **run_kw) -> tuple[dict, LiftTest, int]:
    """``lift_test.run``, then the grasps whose worlds report dropped contacts or rows
    (:data:`CAPACITY_OVERFLOW`) run again -- only those, in a model of their own with nconmax and
    njmax doubled, at most :data:`MAX_CAPACITY_REBUILDS` doublings -- and their results replace
    the first run's (one world of 48,000 that overflows costs a small re-run, not the chunk).
    Where most of the grasps overflowed, the bigger model is built at ``lift_test``'s full size and
    returned for the next chunks (their grasps would overflow the same); else ``lift_test`` itself.
    The doublings count from ``base_nconmax`` (the protocol's; default ``lift_test``'s own), so a
    grown model kept over chunks does not grow past the bound either.
    ``trials``: :meth:`LiftTest.run`'s mask (a re-run takes its grasps' rows of it). ``first``: the result of that
    first run, made already (:func:`run_together`).
    Returns (result, that LiftTest, ``rebuilds`` + the re-runs made); the result's ``"capacity"`` is
    the largest (nconmax, njmax) used and ``"reruns"`` the grasps re-run, where any were."""
    r = first if first is not None else lift_test.run(part, targets=targets, trials=trials, **run_kw)
    lt, level, keep, record = lift_test.lift, lift_test, lift_test, run_kw.pop("record", None)
    bad = r["overflow"].any(axis=1)
    while bad.any():  # dropped contacts or rows: those grasps' verdicts would be wrong
        if level.lift.nconmax >= (lt.nconmax if base_nconmax is None else base_nconmax) << MAX_CAPACITY_REBUILDS:
            pool = "Newton's contact pool or " if lt.contacts == "newton" else ""
            raise BimanwarpError(
                f"lift test: {pool}MuJoCo-Warp's contact/constraint buffers overflowed (OverflowType bits {int(np.bitwise_or.reduce(r['overflow'].ravel()))}) "
                f"in {int(bad.sum())} of {len(bad)} grasps even at nconmax {level.lift.nconmax} / njmax {level.lift.njmax} per world; "
                "raise LiftProtocol.nconmax / njmax")
        rebuilds += 1
        idx = np.flatnonzero(bad)
        bigger = replace(level.cfg, lift=replace(level.lift, nconmax=2 * level.lift.nconmax, njmax=2 * level.lift.njmax))
        full = 2 * len(idx) > lift_test.n_grasps
        level = LiftTest(lift_test.obj, lift_test.hands, lift_test.n_grasps if full else len(idx), bigger,
                         device=lift_test.device, parts=lift_test.parts)
        if full:
            keep = level
        kw = dict(run_kw)
        if record is not None:  # the recorded grasps among those re-run, by their place in idx
            rec = np.asarray(record, dtype=np.int64).reshape(-1)
            again = np.flatnonzero(bad[rec])
            kw["record"] = np.searchsorted(idx, rec[again])
        rr = level.run(np.asarray(part)[idx], targets=None if targets is None else np.asarray(targets)[idx],
                       trials=None if trials is None else np.asarray(trials)[idx], **kw)
        for k in _PER_GRASP_KEYS:
            if k in r:
                r[k][idx] = rr[k]
        if record is not None and len(again):
            r["trajectory"][:, again] = rr["trajectory"]
        r["seconds"] += rr["seconds"]
        r["capacity"] = (int(level.lift.nconmax), int(level.lift.njmax))
        r["reruns"] = r.get("reruns", 0) + len(idx)
        bad = r["overflow"].any(axis=1)
    return r, keep, rebuilds


# ----------------------------------------------------------------------------- results
def trials_held(displacement: np.ndarray, rotation: np.ndarray, threshold: float, rotation_threshold: float | None = None) -> np.ndarray:
    """(B, T) bool: the object stayed within the limits in that trial -- moved less than
    ``threshold`` (m) and, where ``rotation_threshold`` (rad, the strict protocol's) is given, also
    turned less than it. A grasp is held when every trial is (the one rule of :func:`validate`
    and :attr:`ValidationResult.trial_held`)."""
    ok = np.asarray(displacement) < threshold
    if rotation_threshold is not None:
        ok &= np.asarray(rotation) < rotation_threshold
    return ok


@dataclass
class ValidationResult:
    """Per-grasp outcome of :func:`validate` (arrays over the B grasps)."""

    success: np.ndarray  # (B,) bool: held in every trial and penetration within the limit
    held: np.ndarray  # (B,) bool: displacement < threshold in every trial
    displacement: np.ndarray  # (B, T) m, object frame, relative to the hands; T = len(directions), 6 by default
    rotation: np.ndarray  # (B, T) rad, turn of the object (not part of the paper protocol)
    penetration: PenetrationDepths
    reason: np.ndarray  # (B,) str, one of REASONS
    threshold: float
    max_penetration: float
    close_fingers: float
    meta: dict = field(default_factory=dict)
    #: rad: the strict protocol's turn limit (also required in every trial); None: not checked
    rotation_threshold: float | None = None

    def __len__(self) -> int:
        return len(self.success)

    @property
    def trial_held(self) -> np.ndarray:
        """(B, T) bool: the object stayed within the limits in that trial (:func:`trials_held`)."""
        return trials_held(self.displacement, self.rotation, self.threshold, self.rotation_threshold)

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success)) if len(self) else float("nan")

    def summary(self) -> dict:
        n = len(self)
        counts = {r: int(np.sum(self.reason == r)) for r in REASONS}
        return {
            "grasps": n, "success": int(self.success.sum()), "success_rate": self.success_rate,
            "held_rate": float(np.mean(self.held)) if n else float("nan"),
            "penetration_ok_rate": float(np.mean(self.penetration.total <= self.max_penetration)) if n else float("nan"),
            "failures": {r: counts[r] for r in REASONS[1:]},
            "trial_success_rate": [float(x) for x in np.mean(self.trial_held, axis=0)] if n else [],
            "median_displacement_m": float(np.median(self.displacement)) if n else float("nan"),
            "median_penetration_m": float(np.median(self.penetration.total)) if n else float("nan"),
            "close_fingers": self.close_fingers, **self.meta,
        }

    def __str__(self) -> str:
        s = self.summary()
        f = s["failures"]
        grown = (f"; {s['capacity_reruns']} grasp{'' if s.get('capacity_reruns') == 1 else 's'} re-run with solver buffers grown to nconmax {s['nconmax']} / njmax {s['njmax']} "
                 "per world after an overflow" if s.get("capacity_rebuilds") else "")
        # the collision pipeline where it is not every-substep MuJoCo-Warp detection (the files before 2026-12-24), and noslip
        pipeline = f"; {s['contacts']} contacts ({collision_pass_text(s['collide_every'])})" if "contacts" in s else ""
        pipeline += "; stepped by MuJoCo C (its contacts every substep)" if s.get("engine") == "mujoco_c" else ""
        pipeline += f"; noslip {s['noslip_iterations']} (no friction creep)" if "noslip_iterations" in s else ""
        pipeline += (f"; screened at {s['screen_substeps']} substeps, {s['screen_reruns']} trial{'' if s['screen_reruns'] == 1 else 's'} "
                     "re-run" if "screen_substeps" in s else "")
        return (f"{s['success']}/{s['grasps']} grasps valid ({100 * s['success_rate']:.2f} %); failures: "
                f"penetration {f['penetration']}, no contact {f['no contact']}, slipped {f['slipped']}{grown}{pipeline}")

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Flat arrays for ``.npz`` / USD attributes (keys ``valid_*``)."""
        p = self.penetration
        return {
            "valid_success": self.success, "valid_held": self.held, "valid_displacement": self.displacement.astype(np.float32),
            "valid_rotation": self.rotation.astype(np.float32), "valid_reason": self.reason.astype(str),
            "valid_pen_hand_object": p.hand_object.astype(np.float32), "valid_pen_inter_hand": p.inter_hand.astype(np.float32),
            "valid_pen_self": p.self.astype(np.float32), "valid_pen_total": p.total.astype(np.float32),
        }


def classify(held: np.ndarray, pen: PenetrationDepths, cfg: ValidationConfig) -> np.ndarray:
    """Failure reason per grasp: penetration first, then no contact, then slipped."""
    reason = np.full(len(held), "ok", dtype=object)
    bad_pen = pen.penetrating(cfg.penetration)
    no_contact = pen.no_contact(cfg.penetration)
    reason[~held] = "slipped"
    reason[~held & no_contact] = "no contact"
    reason[bad_pen] = "penetration"
    return reason.astype(str)


@dataclass
class _LiftCounts:
    """What :func:`_lift_rows` counts over its runs (:func:`validate` puts them into ``meta``)."""

    sim_seconds: float = 0.0
    rebuilds: int = 0  # capacity rebuilds (models with doubled buffers)
    reruns: int = 0  # grasps re-run for capacity
    capacity: tuple = (0, 0)  # the largest (nconmax, njmax) used
    limited: int = 0  # trials where a solve stopped at an iteration limit
    screened: int = 0  # trials the screen re-ran
    rerun_seconds: float = 0.0  # the screen's re-runs (the companion model, at the protocol's substeps); worker processes: summed
    side_by_side: int = 0  # companion passes run beside another run (overlap_companion: the next chunk's; screen_early_step: the screen's pass; CUDA)
    early: int = 0  # trials re-run from the screen's early start (LiftProtocol.screen_early_step)
    early_flagged: int = 0  # of those, the trials the screen flagged at the end

    def add(self, other: "_LiftCounts") -> None:
        """Another part's counts (a worker process's): the sums, the largest capacity; ``sim_seconds`` left to the caller."""
        self.rebuilds += other.rebuilds
        self.reruns += other.reruns
        self.limited += other.limited
        self.screened += other.screened
        self.rerun_seconds += other.rerun_seconds
        self.side_by_side += other.side_by_side
        self.early += other.early
        self.early_flagged += other.early_flagged
        self.capacity = max(self.capacity, other.capacity)


#: bytes of GPU memory one lift-test world takes at its peak (its share of the model, MuJoCo-Warp's Data and scratch and
#: the captured graph): on an H100 (2026-12-24, before kept_scratch) 84,000 worlds and the screen's 7,560 ran in its
#: 79 GiB, so at most 0.93 MB each, and 96,000 + 5,760 did not, so more than 0.83 MB
CUDA_BYTES_PER_WORLD = 0.93e6
#: the share of a CUDA device's free memory that one validation plans its models to use
CUDA_MEMORY_SHARE = 0.8


def grasps_per_model(B: int, cfg: ValidationConfig, device, free_bytes: int | None = None) -> int:
    """Grasps per lift-test model (:func:`validate`'s chunk) for ``B`` grasps: at most ``cfg.lift.max_worlds`` worlds and,
    on CUDA, what :data:`CUDA_MEMORY_SHARE` of the device's free memory (``free_bytes``, default: the device's now) holds at
    :data:`CUDA_BYTES_PER_WORLD`, the screen's companion included. At least one grasp."""
    T = len(cfg.lift.directions)
    n = min(max(int(B), 1), cfg.lift.max_worlds // T)
    dev = wp.get_device(device)
    cfg = cfg.on_device(dev.is_cuda, B)  # (screen_substeps "auto")
    if dev.is_cuda or free_bytes is not None:
        free = dev.free_memory if free_bytes is None else int(free_bytes)
        share = 1.0 + (cfg.lift.screen_capacity if cfg.lift.screen_substeps else 0.0)  # the companion's worlds too
        n = min(n, int(CUDA_MEMORY_SHARE * free / (CUDA_BYTES_PER_WORLD * T * share)))
    return max(1, n)


def _screen_early(lift_test: LiftTest, part: np.ndarray, targets, ok: np.ndarray) -> tuple[dict, np.ndarray, dict | None]:
    """The screen's pass of one chunk with its early start (``LiftProtocol.screen_early_step`` K): K control steps, then
    the trials that moved most so far (``ok``: of the grasps that pass the penetration check; as many as the companion,
    built at its full size, has worlds; each moved more than ``screen_early_move``; the strict protocol: the larger of
    the displacement and the turn, each over its limit) start their re-run at the full substeps in the companion,
    beside the rest of the pass (:func:`run_together`). Returns (the pass's result, the (B, T) mask of the early
    trials, the companion's result of them, None where there were none).

    The companion is built, and on CUDA its control step captured as a graph (two steps of one grasp, results
    dropped), before the pass starts: a companion without a graph could not run beside it, and its build is no
    simulation time."""
    lift = lift_test.lift
    comp = lift_test.companion()
    if wp.get_device(comp.device).is_cuda and comp._use_graph and comp._graphs.get(comp.lift.substeps) is None:
        comp.run(part[:1], targets=None if targets is None else targets[:1], steps=2)
    with lift_test.hessian_tiling():
        st = lift_test._run_stages(part, targets, None, None, None, None, lift.screen_substeps, pause_at=lift.screen_early_step)
        next(st)  # set up
        disp, rot = next(st)  # K control steps, then the motion so far (B, T)
    rot_limit = getattr(lift, "rotation_threshold", None)
    score = disp / lift.threshold if rot_limit is None else np.maximum(disp / lift.threshold, rot / rot_limit)
    score = np.where(ok[:, None] & np.isfinite(score), score, -1.0)
    early = np.zeros(score.shape, bool)
    early.flat[np.argsort(-score, axis=None, kind="stable")[: comp.n_worlds]] = True
    early &= score > lift.screen_early_move / lift.threshold
    if not early.any():
        return run_together([(lift_test, dict(_stages=st, substeps=lift.screen_substeps))])[0], early, None
    first, rf = run_together([(lift_test, dict(_stages=st, substeps=lift.screen_substeps)),
                              (comp, dict(grasps=part, targets=targets, trials=early))])
    return first, early, rf


def _lift_rows(obj, hands: HandPair, pose: np.ndarray, ok_pen: np.ndarray, cfg: ValidationConfig, lift_test: "LiftTest | None" = None,
               checker: "PenetrationChecker | None" = None, callback=None, parts=None) -> tuple[np.ndarray, np.ndarray, _LiftCounts]:
    """:func:`validate`'s lift test of every grasp of ``pose`` (chunks of :func:`grasps_per_model`; the screen's re-runs and the
    capacity re-runs included). ``ok_pen`` (B,): the grasps that pass the penetration check (the others are never
    re-run by a screen). Returns the (B, 6) displacements and rotations and the counts of the run."""
    B = len(pose)
    T = len(cfg.lift.directions)
    disp, rot = np.zeros((B, T)), np.zeros((B, T))
    checker = checker if checker is not None or cfg.lift.close_fingers <= 0 else PenetrationChecker(obj, hands, cfg.penetration)
    rot_limit = getattr(cfg.lift, "rotation_threshold", None)
    screen = cfg.lift.screen_substeps
    chunk = lift_test.n_grasps if lift_test is not None else grasps_per_model(B, cfg, hands.device)
    n = _LiftCounts()
    nc = cfg.lift.nconmax

    def merge(r, rf, mask):  # a companion pass's trials into the chunk's result
        r["displacement"][mask], r["rotation"][mask] = rf["displacement"][mask], rf["rotation"][mask]

    def beside(comp, part, targets, mask, res):  # a companion pass run_together made: its capacity re-runs, and where it
        # ran beside another run its seconds are inside that run's, so only the re-runs' count here
        shared = res["seconds"] if res.get("side_by_side") else 0.0
        n.side_by_side += bool(res.get("side_by_side"))
        rf, kept, n.rebuilds = _run_with_capacity(comp, part, targets, n.rebuilds, base_nconmax=nc, trials=mask, first=res)
        rf["seconds"] -= shared  # (rf is res, its capacity re-runs' seconds added)
        return rf, kept

    def finish(rows, r, runs, done):
        for x in runs:
            if "capacity" in x:
                n.capacity = max(n.capacity, x["capacity"])
                n.reruns += x["reruns"]
            n.limited += int(x["solver_limit"].sum())
            n.sim_seconds += x["seconds"]
        n.rerun_seconds += sum(x["seconds"] for x in runs[1:])
        disp[rows], rot[rows] = r["displacement"], r["rotation"]
        if callback is not None:
            callback(done, B)

    # LiftProtocol.overlap_companion: a chunk's last companion pass waits for the next chunk's first run, and the two run
    # side by side (run_together); the pass's seconds are then inside that run's
    overlap = bool(screen) and cfg.lift.overlap_companion
    early_step = cfg.lift.screen_early_step if screen else 0  # (checked with the protocol: with a screen, not with overlap)
    pending = None  # (rows, r, runs, mask, part, targets, companion, its owner, done) of the chunk whose last pass waits
    for s in range(0, B, chunk):
        rows = slice(s, s + chunk)
        part = pose[rows]
        if lift_test is None or lift_test.n_grasps < len(part):
            lift_test = LiftTest(obj, hands, len(part), cfg, device=hands.device, parts=parts)
        targets = closed_targets(checker, part, cfg.lift) if cfg.lift.close_fingers > 0 else None
        # with a screen, this first run is at screen_substeps; lift_test stays the chunk's model (its capacity rebuilds too)
        first = None
        if pending is not None:
            p_rows, p_r, p_runs, p_mask, p_part, p_targets, p_comp, p_owner, p_done = pending
            first, p_first = run_together([(lift_test, dict(grasps=part, targets=targets, substeps=screen or None)),
                                           (p_comp, dict(grasps=p_part, targets=p_targets, trials=p_mask))])
            rf, p_owner._companion = beside(p_comp, p_part, p_targets, p_mask, p_first)  # (inside this chunk's run's time)
            merge(p_r, rf, p_mask)
            finish(p_rows, p_r, p_runs + [rf], p_done)
            pending = None
        early = early_r = early_comp = None
        if early_step:  # (overlap is off: no pending pass) the screen's pass, its most moved trials re-run beside it
            first, early, early_r = _screen_early(lift_test, part, targets, ok_pen[rows])
            early_comp = lift_test._companion  # (a capacity rebuild below may hand back another model, without one)
        main = lift_test
        r, lift_test, n.rebuilds = _run_with_capacity(lift_test, part, targets, n.rebuilds, base_nconmax=nc, substeps=screen or None, first=first)
        runs = [r]
        if screen:
            m = cfg.lift.screen_margin
            again = ~trials_held(r["displacement"], r["rotation"], m * cfg.lift.threshold, None if rot_limit is None else m * rot_limit)
            again &= ok_pen[rows, None]  # a grasp that fails the penetration check fails whatever it does here
            if early_r is not None:  # the flagged early trials take their full-substep results (the unflagged keep the
                # screen's: the results of the screen alone, whatever the chunk's size); the other flagged ones go on
                rf, kept = beside(early_comp, part, targets, early, early_r)  # (inside the pass's own time)
                if lift_test is main:  # (a main model rebuilt with doubled buffers builds its own companion, likewise doubled)
                    lift_test._companion = kept
                merge(r, rf, early & again)
                runs.append(rf)
                n.screened += int(early.sum())
                n.early += int(early.sum())
                n.early_flagged += int((early & again).sum())
                again &= ~early
            n.screened += int(again.sum())
            todo = np.flatnonzero(again.ravel())
            while len(todo):  # at full substeps in the companion model, as many passes as it takes
                # (overlap: the companion at its full size, built once, so that its captured graph is kept over the chunks)
                comp = lift_test.companion(None if overlap else len(todo))
                mask = np.zeros(again.shape, bool)
                mask.flat[todo[: comp.n_worlds]] = True
                todo = todo[comp.n_worlds :]
                if overlap and not len(todo) and s + chunk < B:  # the last pass: beside the next chunk's first run
                    pending = (rows, r, runs, mask, part, targets, comp, lift_test, min(B, s + chunk))
                    break
                rf, lift_test._companion, n.rebuilds = _run_with_capacity(comp, part, targets, n.rebuilds, base_nconmax=nc, trials=mask)
                merge(r, rf, mask)
                runs.append(rf)
        if pending is None:
            finish(rows, r, runs, min(B, s + chunk))
    return disp, rot, n


def _lift_part(obj, spec, pose: np.ndarray, ok_pen: np.ndarray, cfg: ValidationConfig, parts) -> tuple[np.ndarray, np.ndarray, _LiftCounts]:
    """One worker process of :func:`_lift_in_processes`: its own hands and models on Warp's CPU device."""
    from .device import quiet_warp

    quiet_warp()
    return _lift_rows(obj, HandPair(spec, device="cpu"), pose, ok_pen, cfg, parts=parts)


def _lift_in_processes(obj, hands: HandPair, pose: np.ndarray, ok_pen: np.ndarray, cfg: ValidationConfig, workers: int,
                       callback=None) -> tuple[np.ndarray, np.ndarray, _LiftCounts]:
    """:func:`_lift_rows` split into ``workers`` contiguous parts, each in its own (spawned) CPU process: Warp's CPU
    kernels run on one core, and every world is simulated on its own, so the parts give the verdicts of one process.
    ``sim_seconds`` is the wall time of the parallel run; the other counters add up."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    parts = convex_decomposition(obj, cfg.decomposition)  # once here (and cached), not once per worker
    bounds = np.linspace(0, len(pose), workers + 1).round().astype(int)
    disp = np.zeros((len(pose), len(cfg.lift.directions)))
    rot = np.zeros_like(disp)
    n = _LiftCounts()
    t0, done = time.perf_counter(), 0
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(_lift_part, obj, hands.spec, pose[a:b], ok_pen[a:b], cfg, parts): (a, b)
                for a, b in zip(bounds[:-1], bounds[1:]) if b > a}
        for f in as_completed(futs):
            a, b = futs[f]
            disp[a:b], rot[a:b], counts = f.result()
            n.add(counts)
            done += b - a
            if callback is not None:
                callback(done, len(pose))
    n.sim_seconds = time.perf_counter() - t0
    return disp, rot, n


def validate(obj, grasps, hands: HandPair | None = None, cfg: ValidationConfig = DEFAULT_VALIDATION, device: str | None = None,
             lift_test: LiftTest | None = None, callback=None, skip_penetrating: bool = False, workers: int = 1) -> ValidationResult:
    """Penetration check and lift test of every grasp (chunks of :func:`grasps_per_model` grasps: ``max_worlds / 6``, on
    CUDA fewer where the free memory holds fewer).

    ``cfg``: :data:`~bimanwarp.config.DEFAULT_VALIDATION` (the paper protocol) or
    :data:`~bimanwarp.config.STRICT_VALIDATION` (squeeze, settle, external force; success also
    needs the turn < ``rotation_threshold`` in every trial).

    ``lift_test``: a prebuilt :class:`LiftTest` of this object to reuse (its size is the chunk).
    ``callback(done, total)`` after each chunk.

    ``skip_penetrating``: grasps that fail the penetration check are not simulated (their verdict
    is "penetration" whatever the lift test says: ``success`` and ``reason`` are the same as
    without it); their ``displacement`` / ``rotation`` are NaN and ``held`` False, and
    ``meta["not_simulated"]`` counts them. For callers that keep only the verdicts (the
    experiments), not for files that record every grasp's motion.

    ``workers`` N > 1 (Warp CPU only): the lift test in N spawned processes, each with a contiguous part of the
    grasps and its own models; Warp's CPU kernels use one core, so N cores run about N x as fast, with the verdicts of
    one process (every world is simulated on its own). ``meta["workers"]`` records N.
    """
    hands = hands or (lift_test.hands if lift_test is not None else HandPair(device=device))
    if lift_test is not None and lift_test.cfg != cfg.on_device(wp.get_device(lift_test.device).is_cuda, lift_test.n_grasps):
        raise BimanwarpError("validate: lift_test was built with another ValidationConfig than cfg")
    pose = _pose_array(grasps, hands)
    B = len(pose)
    checker = PenetrationChecker(obj, hands, cfg.penetration)
    pen = checker(pose) if B else PenetrationDepths(*(np.zeros(0, np.float32) for _ in range(5)))
    T = len(cfg.lift.directions)
    disp, rot = np.zeros((B, T)), np.zeros((B, T))
    ok_pen = ~pen.penetrating(cfg.penetration)
    sim = np.flatnonzero(ok_pen) if skip_penetrating else np.arange(B)
    S = len(sim)
    # LiftProtocol.screen_substeps "auto": 5 on CUDA for lift tests of 1,000 grasps or more (the prebuilt one's size, or
    # the grasps simulated), else off
    cfg = lift_test.cfg if lift_test is not None else cfg.on_device(wp.get_device(hands.device).is_cuda, S)
    rot_limit = getattr(cfg.lift, "rotation_threshold", None)
    screen = cfg.lift.screen_substeps
    workers = int(workers)
    if workers < 1:
        raise BimanwarpError(f"validate: workers must be >= 1, got {workers}")
    if workers > 1 and (lift_test is not None or wp.get_device(hands.device).is_cuda):
        raise BimanwarpError("validate: workers > 1 runs the lift test in that many CPU processes (Warp's CPU kernels use one "
                             "core each); it takes neither a CUDA device (one process fills a GPU) nor a prebuilt lift_test")
    workers = min(workers, S) if S > 1 else 1  # the processes that get grasps (one grasp runs here)
    t0 = time.perf_counter()
    if workers > 1:
        disp[sim], rot[sim], n = _lift_in_processes(obj, hands, pose[sim], ok_pen[sim], cfg, workers, callback)
    else:
        disp[sim], rot[sim], n = _lift_rows(obj, hands, pose[sim], ok_pen[sim], cfg, lift_test, checker, callback)
    held = trials_held(disp, rot, cfg.lift.threshold, rot_limit).all(axis=1)
    if skip_penetrating:  # not simulated: no motion to report, and never counted as held
        disp[~ok_pen], rot[~ok_pen], held[~ok_pen] = np.nan, np.nan, False
    meta = {"device": hands.device, "seconds": time.perf_counter() - t0, "sim_seconds": n.sim_seconds,
            "object_mass_kg": float(cfg.lift.density * obj.volume), "density": cfg.lift.density, "friction": cfg.lift.friction}
    if S < B:
        meta.update(not_simulated=int(B - S))
    if workers > 1:
        meta.update(workers=workers)
    if screen:
        meta.update(screen_substeps=int(screen), screen_reruns=n.screened, screen_rerun_seconds=n.rerun_seconds)
        if cfg.lift.overlap_companion or cfg.lift.screen_early_step:
            meta.update(screen_side_by_side=n.side_by_side)
        if cfg.lift.screen_early_step:  # the early start's re-runs, and how many of them the screen flagged at the end
            meta.update(screen_early_step=int(cfg.lift.screen_early_step), screen_early_reruns=n.early, screen_early_flagged=n.early_flagged)
    if n.limited:  # trials where some substep's solve stopped at LiftProtocol.iterations / ls_iterations (SOLVER_LIMIT)
        meta.update(solver_limit_trials=n.limited)
    if n.rebuilds:
        meta.update(capacity_rebuilds=n.rebuilds, capacity_reruns=n.reruns, nconmax=n.capacity[0], njmax=n.capacity[1])
    if cfg.lift.engine != "mujoco_warp":  # (MuJoCo C: its own contacts, every substep)
        meta.update(engine=cfg.lift.engine)
    elif cfg.lift.contacts != "mujoco" or cfg.lift.collision_period != 1:  # every-substep MuJoCo-Warp detection is not named (files before 2026-12-24 have none)
        meta.update(contacts=cfg.lift.contacts, collide_every=int(cfg.lift.collision_period), contact_gap_m=float(cfg.lift.contact_gap))
    if cfg.lift.noslip_iterations:  # likewise: off in every earlier file
        meta.update(noslip_iterations=int(cfg.lift.noslip_iterations))
    if cfg.lift.close_fingers > 0:
        meta.update(squeeze_rule=cfg.lift.squeeze_rule, close_fingers_rad=float(cfg.lift.close_fingers), target_ramp_s=float(cfg.lift.target_ramp))
    if getattr(cfg.lift, "force_per_kg", 0.0) > 0:
        meta.update(protocol="strict", force_n=float(cfg.lift.force_per_kg * meta["object_mass_kg"]),
                    settle_s=float(cfg.lift.settle), rotation_threshold_rad=float(rot_limit))
    return ValidationResult(held & ok_pen, held, disp, rot, pen, classify(held, pen, cfg), cfg.lift.threshold,
                            cfg.penetration.max_total, cfg.lift.close_fingers, meta, rot_limit)


__all__ = [
    "REASONS", "HandInertials", "LiftTest", "PenetrationChecker", "PenetrationDepths", "ValidationResult", "classify",
    "closed_targets", "collision_point_positions", "collision_points", "contact_squeeze_targets", "convex_decomposition", "fast_mujoco_warp_host_index", "grasps_per_model", "hand_inertials", "penetration_depths", "run_together", "trial_directions",
    "trials_held", "validate",
]


# ----------------------------------------------------------------------------- recording one grasp
def record_grasp(obj, grasps, index: int, cfg: ValidationConfig = DEFAULT_VALIDATION, device: str | None = None,
                 hands: HandPair | None = None, steps: int | None = None) -> tuple[np.ndarray, list[str]]:
    """Simulate grasp ``index`` of ``grasps`` (a GraspSet or a (B, 62) pose array) in its own
    :class:`LiftTest` (one grasp, all trials of ``cfg``) and return ``(trajectory, body_labels)``:
    ``trajectory`` (steps + 1, T, bodies per world, 7) is every body's pose (p, quat x y z w, object
    frame) at t = 0 and after every control step (the strict protocol's settle steps included),
    bodies in the order of ``body_labels`` (``right/<link>``, ``left/<link>``, ``object``).
    ``cfg.lift.close_fingers`` > 0 closes the PD targets as :func:`validate` does.
    For :func:`bimanwarp.usd.write_recording`."""
    hands = hands or HandPair(device=device)
    pose = _pose_array(grasps, hands)
    if not 0 <= int(index) < len(pose):
        raise BimanwarpError(f"record: grasp index must be in [0, {len(pose)}), got {index}")
    part = pose[int(index) : int(index) + 1]
    lift = LiftTest(obj, hands, 1, cfg, device=device if device is not None else hands.device)
    targets = closed_targets(PenetrationChecker(obj, hands, cfg.penetration), part, cfg.lift) if cfg.lift.close_fingers > 0 else None
    r, _, _ = _run_with_capacity(lift, part, targets, steps=steps, record=[0])
    return r["trajectory"][:, 0], r["body_labels"]


__all__ += ["record_grasp"]
