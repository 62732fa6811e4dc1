"""The paper's experiments. For now: the diversity metric (per-joint entropy).

Other experiments (density, friction, diameter, baselines) follow with the validator.
"""

from __future__ import annotations

import numpy as np

from .config import DIVERSITY
from .errors import BimanwarpError


def joint_entropy(q, lower, upper, bins: int = DIVERSITY.bins) -> tuple[float, float]:
    """Diversity of a grasp set as ``(H_mean, H_std)`` of its per-joint entropies (nats).

    Definition (fixed; BimanGrasp reports 4.39 +- 0.47 for its dataset):

    * ``q`` is (N, J) joint angles -- for bimanual grasps the 44 joints of both hands
      (:func:`grasp_joints`), each hand's joints counted as separate joints;
    * joint j's range ``[lower[j], upper[j]]`` is cut into ``bins`` (100) equal-width bins; a
      value outside the range counts in the nearest end bin, a value equal to ``upper[j]`` in
      the last bin;
    * ``H_j = -sum_k p_jk ln p_jk`` with ``p_jk`` the fraction of the N grasps in bin k
      (``0 ln 0 = 0``), so ``0 <= H_j <= ln(bins)`` (= 4.605 for 100 bins, reached by a set
      uniform over the bins);
    * ``H_mean`` and ``H_std`` are the mean and the population standard deviation (ddof = 0) of
      ``H_j`` over the J joints.

    A joint with ``upper == lower`` has every sample in one bin (H_j = 0).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] == 0 or q.shape[1] == 0:
        raise BimanwarpError(f"joint_entropy needs an (N, J) array with N, J > 0, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise BimanwarpError("joint_entropy: joint angles contain NaN or inf")
    lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (q.shape[1],))
    hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (q.shape[1],))
    if np.any(hi < lo):
        raise BimanwarpError("joint_entropy: an upper limit is below its lower limit")
    bins = int(bins)
    if bins < 1:
        raise BimanwarpError(f"joint_entropy: bins must be >= 1, got {bins}")
    width = np.where(hi > lo, hi - lo, 1.0)
    k = np.clip(np.floor((q - lo) / width * bins), 0, bins - 1).astype(np.int64)  # (N, J)
    counts = np.zeros((q.shape[1], bins))
    np.add.at(counts, (np.broadcast_to(np.arange(q.shape[1]), k.shape), k), 1.0)
    p = counts / q.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.sum(np.where(p > 0, p * np.log(p), 0.0), axis=1)
    return float(h.mean()), float(h.std())


def grasp_joints(pose, hand_dim: int | None = None) -> np.ndarray:
    """The (N, 44) joint angles of (N, 62) bimanual poses: ``pose[:, 9:31]`` (right) and
    ``pose[:, 40:62]`` (left) -- each hand's ``t (3) | rot6d (6) | q (22)``."""
    if hand_dim is None:
        from .assets import load_hand_spec

        hand_dim = load_hand_spec().pose_dim
    p = np.asarray(pose)
    if p.ndim != 2 or p.shape[1] != 2 * hand_dim:
        raise BimanwarpError(f"grasp_joints needs (N, {2 * hand_dim}) poses, got {p.shape}")
    return np.concatenate([p[:, 9:hand_dim], p[:, hand_dim + 9 :]], axis=1)


def diversity(grasps, bins: int = DIVERSITY.bins) -> tuple[float, float]:
    """``(H_mean, H_std)`` of a :class:`~bimanwarp.grasps.GraspSet` (or (N, 62) poses) over the 44
    joints, with the Shadow Hand's joint limits (shared by both hands); see :func:`joint_entropy`."""
    from .assets import load_hand_spec

    spec = load_hand_spec()
    pose = getattr(grasps, "pose", grasps)
    q = grasp_joints(pose, spec.pose_dim)
    lo = np.concatenate([spec.joint_lower, spec.joint_lower])
    hi = np.concatenate([spec.joint_upper, spec.joint_upper])
    return joint_entropy(q, lo, hi, bins)


__all__ = ["diversity", "grasp_joints", "joint_entropy"]
