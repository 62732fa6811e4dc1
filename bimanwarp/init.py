"""Initial two-hand poses around an object (paper Step 1, DexGraspNet style), seeded.

For grasp b: a point p is drawn (farthest-point spread) on the object's convex hull inflated
radially by ``InitConfig.inflate``; n is the unit direction from p to the closest point q of
the (un-inflated) hull. The right hand approaches along n jittered inside a cone of half-angle
``cone`` with a random roll; its palm root is backed off ``distance`` (uniform in the range)
from q along the approach. The left hand does the same from the opposite side: p mirrored
through the object's vertical axis ((x, y, z) -> (-x, -y, z)), as the public BimanGrasp code.
The hand's approach axis is its palm normal tilted towards the fingers, ``approach_tilt`` from
the finger axis. Joints: truncated normal around the relaxed pose, sigma = jitter * range.
Contacts: ``n_contacts`` uniform indices per hand into its contact candidates.

Single-hand modes (``hand_mode="right"`` / ``"left"``): the same draws (so the active hand starts
exactly where it would in a bimanual batch of the same seed), then the other hand is replaced
by :func:`park_pose` -- ``PARK_DISTANCE`` from the object along a diagonal, identity rotation,
zero joints -- where neither the energy nor the lift test can let it touch the object.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .config import DEFAULT, InitConfig
from .errors import BimanwarpError
from .hand import HandPair
from .objects import ObjectModel


def _rotation_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) taking unit vectors a (N, 3) to b (N, 3)."""
    v = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)
    K = np.zeros((len(a), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    K = K - K.transpose(0, 2, 1)
    R = np.eye(3) + K + K @ K * (1.0 / np.maximum(1.0 + c, 1e-9))[:, None, None]
    anti = c < -1 + 1e-9  # a == -b: rotate by pi about any axis orthogonal to a
    if anti.any():
        ax = np.cross(a[anti], np.where(np.abs(a[anti, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        R[anti] = 2 * ax[:, :, None] * ax[:, None, :] - np.eye(3)
    return R


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    K = np.zeros((len(axis), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


def _truncated_normal(rng, mean, sigma, lo, hi, size):
    out = rng.normal(mean, sigma, size=size)
    bad = (out < lo) | (out > hi)
    while bad.any():
        out[bad] = rng.normal(np.broadcast_to(mean, size)[bad], np.broadcast_to(sigma, size)[bad])
        bad = (out < lo) | (out > hi)
    return out


#: Distance (m) of a parked hand from the object's centre, along (+-1, +-1, 1)/sqrt(3): beyond any
#: reach / cull test, and far from every gravity axis of the lift test (a dropped object falls
#: 1/2 g t^2 = 19.6 m in 2 s along an axis; the nearest an axis comes to the parked hand is
#: sqrt(2/3) PARK_DISTANCE = 40.8 m).
PARK_DISTANCE = 50.0


def park_pose(hands: HandPair, side: int, centre=np.zeros(3)) -> np.ndarray:
    """The (hand_dim,) pose of hand ``side`` (0 right, 1 left) parked out of the way."""
    direction = np.array([1.0 if side == 0 else -1.0, 1.0, 1.0]) / np.sqrt(3.0)
    t = np.asarray(centre, np.float64) + PARK_DISTANCE * direction
    q = np.clip(np.zeros(hands.n_joints), hands.joint_lower, hands.joint_upper)
    pair = hands.make_pose(np.stack([t, t])[None], np.stack([np.eye(3), np.eye(3)])[None], np.stack([q, q])[None])
    return pair[0, side * hands.hand_dim:(side + 1) * hands.hand_dim].astype(np.float32)


def park_hand(pose: np.ndarray, hands: HandPair, side: int, centre=np.zeros(3)) -> np.ndarray:
    """A copy of (B, 62) ``pose`` with hand ``side`` replaced by :func:`park_pose`."""
    out = np.array(pose, dtype=np.float32, copy=True)
    out[:, side * hands.hand_dim:(side + 1) * hands.hand_dim] = park_pose(hands, side, centre)
    return out


def farthest_point_indices(p: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of k points of p spread by farthest-point sampling from a random start."""
    k = min(k, len(p))
    idx = [int(rng.integers(len(p)))]
    d = np.linalg.norm(p - p[idx[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(p - p[i], axis=1))
    return np.array(idx)


def initialize(obj: ObjectModel, hands: HandPair, batch: int, seed: int = 0, cfg: InitConfig = DEFAULT.init,
               hand_mode: str = "both") -> tuple[np.ndarray, np.ndarray]:
    """(pose (B, 62) float32, contacts (B, 8) int32) for ``batch`` grasps of ``obj``.

    ``hand_mode`` "right" / "left": the other hand is parked (:func:`park_hand`)."""
    if hand_mode not in ("both", "right", "left"):
        raise BimanwarpError(f"hand_mode must be both, right or left, got {hand_mode!r}")
    if batch < 1:
        raise BimanwarpError(f"batch must be at least 1, got {batch}")
    rng = np.random.default_rng(seed)
    hull = obj.trimesh.convex_hull
    v = hull.vertices
    centre = v.mean(0)
    inflated = trimesh.Trimesh(v + cfg.inflate * (v - centre) / np.linalg.norm(v - centre, axis=1, keepdims=True), hull.faces).convex_hull
    dense, _ = trimesh.sample.sample_surface(inflated, max(100 * batch, 2000) if batch <= 2000 else 20 * batch, seed=int(rng.integers(2**31)))
    p_right = np.asarray(dense)[farthest_point_indices(np.asarray(dense), batch, rng)] if batch <= 4096 else np.asarray(dense)[rng.choice(len(dense), batch, replace=False)]
    p_left = p_right * np.array([-1.0, -1.0, 1.0]) + centre * np.array([2.0, 2.0, 0.0])

    # closest points on the hull through the same Warp mesh query as the energy
    hull_obj = ObjectModel("hull", np.asarray(hull.vertices), np.asarray(hull.faces, dtype=np.int32), 1.0, 0.0, 1.0, np.zeros(3), [])
    spec = hands.spec
    tilt = cfg.approach_tilt
    # approach axis in the hand frame: palm normal (-y for both hands) tilted towards +z
    a_hand = np.cos(tilt) * np.array([0.0, 0.0, 1.0]) + np.sin(tilt) * spec.palm_normal
    a_hand /= np.linalg.norm(a_hand)
    t = np.zeros((batch, 2, 3))
    R = np.zeros((batch, 2, 3, 3))
    for h, p in enumerate((p_right, p_left)):
        q = hull_obj.signed_distance(p)[2].astype(np.float64)
        n = q - p
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        # jitter the approach inside the cone: tilt n by an angle in [0, cone] about a random axis
        perp = np.cross(n, rng.normal(size=(batch, 3)))
        perp /= np.linalg.norm(perp, axis=1, keepdims=True)
        approach = np.einsum("bij,bj->bi", _axis_angle(perp, rng.uniform(0, cfg.cone, batch)), n)
        # rotate the hand's approach axis onto the approach direction, then roll about it
        R_align = _rotation_to(np.broadcast_to(a_hand, (batch, 3)), approach)
        R_roll = _axis_angle(approach, rng.uniform(0, 2 * np.pi, batch))
        R[:, h] = R_roll @ R_align
        d = rng.uniform(*cfg.distance, batch)
        t[:, h] = q - d[:, None] * approach

    lo, hi = hands.joint_lower, hands.joint_upper
    joints = _truncated_normal(rng, spec.relaxed_pose, cfg.jitter * (hi - lo), lo, hi, (batch, 2, hands.n_joints))
    pose = hands.make_pose(t, R, joints)
    contacts = rng.integers(0, hands.n_points("contact_candidates"), size=(batch, 2 * cfg.n_contacts)).astype(np.int32)
    if hand_mode != "both":
        pose = park_hand(pose, hands, 1 if hand_mode == "right" else 0)
    return pose, contacts
