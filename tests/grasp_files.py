"""Tiny grasp files for the viewer and render tests: 3 hand-built grasps of a box (no synthesis), a
validated stage, its .npz, and a synthetic lift-test recording (no simulation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from bimanwarp.grasps import ENERGY_TERMS, GraspSet
from bimanwarp.objects import make_object
from bimanwarp.usd import write_grasp_arrays, write_grasps, write_recording

BOX = (0.078, 0.06, 0.22)
REASONS = np.array(["ok", "penetration", "slipped"])


def box_grasps(hand_pair) -> GraspSet:
    """Grasp 0: palms on the box's big faces; 1: the pair turned 90 degrees about z and lower; 2: fingers bent, palms off the box."""
    m = trimesh.creation.box(BOX)
    box = make_object(m.vertices, m.faces, name="box")
    y = BOX[1] / 2 + 0.0111
    Rr, Rl = np.eye(3), np.diag([-1.0, -1.0, 1.0])
    c, s = 0.0, 1.0
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([[[0.021, y, -0.09], [0.021, -y, -0.09]],
                  [Rz @ [0.021, y + 0.01, -0.15], Rz @ [0.021, -y - 0.01, -0.15]],
                  [[0.021, y + 0.03, -0.05], [0.021, -y - 0.03, -0.05]]])
    R = np.array([[Rr, Rl], [Rz @ Rr, Rz @ Rl], [Rr, Rl]])
    q = np.zeros((3, 2, hand_pair.n_joints))
    q[2] = 0.5 * (hand_pair.joint_lower + hand_pair.joint_upper)
    pose = hand_pair.make_pose(t, R, q)
    B = len(pose)
    contacts = np.tile(np.array([0, 10, 20, 30, 0, 10, 20, 30]), (B, 1)) + np.arange(B)[:, None]
    terms = {k: np.linspace(0.1, 0.3, B) * (i + 1) for i, k in enumerate(ENERGY_TERMS)}
    return GraspSet.from_object(box, pose, contacts, np.array([1.5, 2.5, 3.5]), terms, {"test": True})


def validation(n: int = 3) -> dict[str, np.ndarray]:
    return {"success": REASONS[:n] == "ok", "reason": REASONS[:n], "displacement": np.full((n, 6), 0.001, np.float32),
            "pen_total": np.full(n, 1e-4, np.float32), "pen_hand_object": np.full(n, 1e-4, np.float32),
            "pen_inter_hand": np.zeros(n, np.float32), "pen_self": np.zeros(n, np.float32)}


def write_files(folder: Path, hand_pair) -> dict[str, Path]:
    """``validated.usda`` (+ ``validated.npz``), ``plain.usda`` (not validated) and ``rec.usda`` (grasp 0, 4 steps)."""
    g = box_grasps(hand_pair)
    folder.mkdir(parents=True, exist_ok=True)
    val = write_grasps(folder / "validated.usda", g, hands=hand_pair)
    write_grasp_arrays(val, {f"valid:{k}": v for k, v in validation().items()})
    npz = g.save_npz(folder / "validated.npz")
    with np.load(npz) as z:
        data = {k: z[k] for k in z.files}
    np.savez(npz, **data, **{f"valid_{k}": v for k, v in validation().items()})
    plain = write_grasps(folder / "plain.usda", g, hands=hand_pair)
    # a synthetic recording: hands still at grasp 0, the object sliding 1 cm per step along each trial's direction
    steps = 4
    tf = hand_pair.forward(g.pose[:1], points=()).body_tf.numpy()[0].astype(np.float64)  # (2, NB, 7)
    nb = hand_pair.n_bodies
    labels = [f"{side}/{b}" for h, side in enumerate(("right", "left")) for b in hand_pair.hands[h].spec.body_names] + ["object"]
    dirs = np.array([(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)], dtype=np.float64)
    traj = np.zeros((steps + 1, 6, 2 * nb + 1, 7))
    traj[:, :, :nb] = tf[0]
    traj[:, :, nb:2 * nb] = tf[1]
    traj[:, :, -1, 6] = 1.0
    traj[:, :, -1, :3] = 0.01 * np.arange(steps + 1)[:, None, None] * dirs[None]
    rec = write_recording(folder / "rec.usda", g, 0, traj, labels, hands=hand_pair)
    return {"validated": val, "npz": npz, "plain": plain, "recording": rec}
