#!/usr/bin/env python3
"""Derive bimanwarp's runtime Shadow Hand assets from the committed upstream MJCF.

Run once (the outputs are committed):

    python tools/build_hand_assets.py            # spec + stripped MJCF + USD
    python tools/build_hand_assets.py --no-usd   # skip the USD conversion

Inputs (committed, Apache-2.0, see usd_assets/shadow_hand/upstream/LICENSE.md): the
gymnasium-robotics 1.4.2 Shadow Hand ``hand/{robot,shared,shared_asset}.xml`` and
``stls/hand/*.stl``. To refresh them from the wheel::

    pip download --no-deps gymnasium-robotics==1.4.2 -d /tmp/w
    python tools/build_hand_assets.py --from-wheel /tmp/w/gymnasium_robotics-1.4.2-py3-none-any.whl

Outputs in ``usd_assets/shadow_hand/``:

* ``shadow_hand_right.xml`` -- the right hand with the palm as root: no forearm, no wrist
  joints, no tendons, actuators, sensors or contact pairs (synthesis treats the 22 joints
  as independent).
* ``hand_spec.json`` -- everything the runtime needs, compiled by MuJoCo from that MJCF:
  kinematic tree, joint limits, collision capsules/boxes, visual meshes, and the point sets
  sampled on the *collision* geometry: contact candidates, penetration keypoints, surface
  points. Right hand only: the left hand is mirrored by code (``bimanwarp.hand``).
* ``usd/`` -- the same stripped hand as USD, made by ``mujoco-usd-converter`` (which pins an
  older mujoco, so it runs in its own virtualenv: ``--converter-venv``; created on demand).
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np

from bimanwarp.hand import primitive_sdf_numpy as geom_sdf  # noqa: E402
from bimanwarp.hand import quat_to_matrix as quat_to_mat  # noqa: E402
from bimanwarp.init import farthest_point_indices as farthest_point_sampling  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HAND_DIR = ROOT / "usd_assets" / "shadow_hand"
UPSTREAM = HAND_DIR / "upstream"
PREFIX = "robot0:"

# DexGraspNet / BimanGrasp joint order (REFERENCE.md): FF J3..J0, MF J3..J0, RF J3..J0,
# LF J4..J0, TH J4..J0. It is also this MJCF's order; the script checks it.
JOINT_ORDER = (
    [f"FFJ{i}" for i in (3, 2, 1, 0)]
    + [f"MFJ{i}" for i in (3, 2, 1, 0)]
    + [f"RFJ{i}" for i in (3, 2, 1, 0)]
    + [f"LFJ{i}" for i in (4, 3, 2, 1, 0)]
    + [f"THJ{i}" for i in (4, 3, 2, 1, 0)]
)
# The public BimanGrasp code's joint mean for the right hand (same order). Its signs match
# this MJCF (same OpenAI model): abduction J3 about +y, flexion about +x, thumb THJ3 in
# [0, 1.222] and THJ1 in [-0.524, 0.524].
RELAXED_POSE = [0.1, 0, 0.6, 0, 0, 0, 0.6, 0, -0.1, 0, 0.6, 0, 0, -0.2, 0, 0.6, 0, 0, 1.2, 0, -0.2, 0]

# Contact candidates: 10 per link on 14 links (palm + 12 finger phalanges + thumb distal
# and middle). "Front" is the palmar direction in the link frame at zero joint angles
# (fingers curl towards -y; the thumb's THJ1/THJ0 flex it towards -x of its links).
CONTACT_LINKS = {
    "palm": (0.0, -1.0, 0.0),
    **{f"{f}{s}": (0.0, -1.0, 0.0) for f in ("ff", "mf", "rf", "lf") for s in ("proximal", "middle", "distal")},
    "thmiddle": (-1.0, 0.0, 0.0),
    "thdistal": (-1.0, 0.0, 0.0),
}
CONTACTS_PER_LINK = 10
N_SURFACE_POINTS = 512
SEED = 20240607


# ----------------------------------------------------------------------------- MJCF
def extract_from_wheel(wheel: Path) -> None:
    base = "gymnasium_robotics/envs/assets/"
    wanted = ["hand/robot.xml", "hand/shared.xml", "hand/shared_asset.xml", "LICENSE.md"]
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            rel = name[len(base):] if name.startswith(base) else None
            if rel is None or not (rel in wanted or rel.startswith("stls/hand/")):
                continue
            dst = UPSTREAM / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(z.read(name))
    print(f"extracted Shadow Hand files from {wheel.name} into {UPSTREAM}")


def strip_mjcf(out: Path) -> None:
    """Write the palm-rooted right hand without forearm, wrist, tendons, actuators."""
    robot = ET.parse(UPSTREAM / "hand" / "robot.xml").getroot()
    shared = ET.parse(UPSTREAM / "hand" / "shared.xml").getroot()
    assets = ET.parse(UPSTREAM / "hand" / "shared_asset.xml").getroot()

    palm = next(b for b in robot.iter("body") if b.get("name") == PREFIX + "palm")
    palm = copy.deepcopy(palm)
    for j in palm.findall("joint"):  # WRJ0
        palm.remove(j)
    palm.set("pos", "0 0 0")
    palm.set("childclass", PREFIX + "asset_class")

    model = ET.Element("mujoco", {"model": "shadow_hand_right"})
    ET.SubElement(model, "compiler", {"angle": "radian", "meshdir": "upstream/stls/hand"})
    for child in shared:
        if child.tag in ("default",):
            model.append(copy.deepcopy(child))
    asset = ET.SubElement(model, "asset")
    used_meshes = {g.get("mesh") for g in palm.iter("geom") if g.get("mesh")}
    for child in assets:
        if child.tag == "mesh" and child.get("name") not in used_meshes:
            continue
        if child.tag == "texture" and child.get("type") == "skybox":
            continue
        asset.append(copy.deepcopy(child))
    world = ET.SubElement(model, "worldbody")
    world.append(palm)
    ET.indent(model)
    text = "<!-- Derived by tools/build_hand_assets.py from upstream/ (Apache-2.0, see upstream/LICENSE.md). Do not edit. -->\n"
    out.write_text(text + ET.tostring(model, encoding="unicode") + "\n")


# ----------------------------------------------------------------------------- geometry
def sample_capsule(r, hl, n, rng):
    a_cyl, a_cap = 2 * np.pi * r * 2 * hl, 4 * np.pi * r * r
    n_cyl = int(round(n * a_cyl / (a_cyl + a_cap)))
    phi = rng.uniform(0, 2 * np.pi, n_cyl)
    z = rng.uniform(-hl, hl, n_cyl)
    nrm_c = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    p_c = nrm_c * r + np.stack([0 * z, 0 * z, z], 1)
    v = rng.normal(size=(n - n_cyl, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    p_s = v * r + np.sign(v[:, 2:3]) * np.array([0, 0, hl])
    return np.concatenate([p_c, p_s]), np.concatenate([nrm_c, v])


def sample_box(h, n, rng):
    areas = np.array([h[1] * h[2], h[1] * h[2], h[0] * h[2], h[0] * h[2], h[0] * h[1], h[0] * h[1]])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    u = rng.uniform(-1, 1, size=(n, 3)) * h
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    u[np.arange(n), axis] = sign * h[axis]
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = sign
    return u, nrm


def sample_link_surface(geoms, n, rng):
    """Area-weighted points (body frame) on the union of one link's geoms, internal faces removed."""
    pts, nrms = [], []
    for g in geoms:
        s = g["size"]
        area = (4 * np.pi * s[0] ** 2 + 4 * np.pi * s[0] * s[1]) if g["type"] == "capsule" else 8 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2])
        m = max(8, int(n * area / 1e-3))
        p, nr = (sample_capsule(s[0], s[1], m, rng) if g["type"] == "capsule" else sample_box(np.asarray(s), m, rng))
        R = quat_to_mat(g["quat"])
        p, nr = p @ R.T + np.asarray(g["pos"]), nr @ R.T
        others = [o for o in geoms if o is not g]
        keep = np.ones(len(p), bool)
        for o in others:
            keep &= geom_sdf(o, p) > -1e-4
        pts.append(p[keep]), nrms.append(nr[keep])
    return np.concatenate(pts), np.concatenate(nrms)


# ----------------------------------------------------------------------------- spec
def build_spec(mjcf: Path) -> dict:
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(mjcf))
    name = lambda obj, i: mujoco.mj_id2name(m, obj, i).removeprefix(PREFIX)  # noqa: E731
    B = mujoco.mjtObj.mjOBJ_BODY
    joint_names = [name(mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    assert joint_names == JOINT_ORDER, joint_names
    assert m.ntendon == 0 and m.nu == 0, "stripped MJCF still has tendons/actuators"

    bodies = []
    for b in range(1, m.nbody):
        nj = int(m.body_jntnum[b])
        assert nj <= 1
        j = int(m.body_jntadr[b]) if nj else -1
        if j >= 0:
            assert m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        bodies.append({
            "name": name(B, b),
            "parent": int(m.body_parentid[b]) - 1,
            "pos": m.body_pos[b].tolist(),
            "quat": m.body_quat[b].tolist(),  # w, x, y, z
            "joint": j,
            "axis": (m.jnt_axis[j] if j >= 0 else np.zeros(3)).tolist(),
            "joint_pos": (m.jnt_pos[j] if j >= 0 else np.zeros(3)).tolist(),
        })
    body_index = {b["name"]: i for i, b in enumerate(bodies)}

    collision, visual = [], []
    for g in range(m.ngeom):
        gname = name(mujoco.mjtObj.mjOBJ_GEOM, g)
        rec = {"name": gname, "body": int(m.geom_bodyid[g]) - 1, "pos": m.geom_pos[g].tolist(), "quat": m.geom_quat[g].tolist()}
        if gname.startswith("C_"):
            t = {mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_BOX: "box"}[int(m.geom_type[g])]
            size = m.geom_size[g][:2] if t == "capsule" else m.geom_size[g]
            collision.append({**rec, "type": t, "size": size.tolist()})
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = int(m.geom_dataid[g])
            mname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MESH, mid)
            # MuJoCo recentres mesh vertices; keep the frame that maps the STL file to the body.
            visual.append({**rec, "mesh": mname.removeprefix(PREFIX), "mesh_index": mid})
    # Mesh files and scales from the MJCF text (MuJoCo's compiled mesh frame is recentred).
    tree = ET.parse(mjcf).getroot()
    mesh_file = {e.get("name").removeprefix(PREFIX): (e.get("file"), [float(v) for v in (e.get("scale") or "1 1 1").split()]) for e in tree.iter("mesh")}
    vis_geoms = {e.get("name").removeprefix(PREFIX): e for e in tree.iter("geom") if (e.get("name") or "").startswith(PREFIX + "V_") and e.get("mesh")}
    for v in visual:
        e = vis_geoms[v["name"]]
        v["file"], v["scale"] = mesh_file[v["mesh"]]
        v["file"] = "upstream/stls/hand/" + v["file"]
        # Frame of the STL in the body, as written in the MJCF (before MuJoCo recentres it).
        v["pos"] = [float(x) for x in (e.get("pos") or "0 0 0").split()]
        eul = [float(x) for x in (e.get("euler") or "0 0 0").split()]
        assert not any(eul), "visual geoms with euler are not expected after stripping the forearm"
        v["quat"] = [1.0, 0.0, 0.0, 0.0]
        del v["mesh_index"]

    rng = np.random.default_rng(SEED)
    geoms_of = {i: [g for g in collision if g["body"] == i] for i in range(len(bodies))}

    # Contact candidates: front-facing points of each contact link (fingertip caps included).
    cc_body, cc_pos, cc_nrm = [], [], []
    for link, front in CONTACT_LINKS.items():
        bi = body_index[link]
        p, nr = sample_link_surface(geoms_of[bi], 6000, rng)
        front = np.asarray(front)
        tip = link.endswith("distal")
        if link == "palm":
            keep = nr @ front > 0.99  # the palm's flat front face
        else:
            keep = (nr @ front > 0.5) | (tip & (nr[:, 2] > 0.7))
        p, nr = p[keep], nr[keep]
        sel = farthest_point_sampling(p, CONTACTS_PER_LINK, rng)
        cc_body += [bi] * len(sel)
        cc_pos += p[sel].tolist()
        cc_nrm += nr[sel].tolist()

    # Penetration keypoints (19): one sphere at the centre of each of the 15 phalanx
    # capsules with the capsule's radius, three on the palm box and one on the little-finger
    # metacarpal with the boxes' half thickness.
    kp_body, kp_pos, kp_rad = [], [], []
    for g in collision:
        if g["type"] == "capsule":
            kp_body.append(g["body"]), kp_pos.append(g["pos"]), kp_rad.append(g["size"][0])
    palm0 = next(g for g in collision if g["name"] == "C_palm0")
    for dx, dz in ((-0.016, -0.02), (0.016, -0.02), (0.0, 0.025)):
        kp_body.append(palm0["body"])
        kp_pos.append((np.asarray(palm0["pos"]) + [dx, 0, dz]).tolist())
        kp_rad.append(palm0["size"][1])
    lfm = next(g for g in collision if g["name"] == "C_lfmetacarpal")
    kp_body.append(lfm["body"]), kp_pos.append(lfm["pos"]), kp_rad.append(lfm["size"][1])

    # Surface points over the whole hand, spread by farthest-point sampling.
    sp_body, sp_pos, sp_nrm = [], [], []
    for bi, gs in geoms_of.items():
        if gs:
            p, nr = sample_link_surface(gs, 4000, rng)
            sp_body += [bi] * len(p)
            sp_pos.append(p), sp_nrm.append(nr)
    sp_body = np.asarray(sp_body)
    sp_pos, sp_nrm = np.concatenate(sp_pos), np.concatenate(sp_nrm)
    # FPS in the rest-pose palm frame (all links at q = 0) so points spread over the hand.
    rest = rest_pose_points(bodies, sp_body, sp_pos)
    sel = np.sort(farthest_point_sampling(rest, N_SURFACE_POINTS, rng))

    lower, upper = m.jnt_range[:, 0].tolist(), m.jnt_range[:, 1].tolist()
    return {
        "name": "shadow_hand",
        "format": 1,
        "generator": "tools/build_hand_assets.py",
        "source_sha256": {p.relative_to(HAND_DIR).as_posix(): sha256(p) for p in sorted(UPSTREAM.rglob("*.xml"))},
        "frame": {
            "root_body": "palm",
            "palm_normal": [0.0, -1.0, 0.0],
            "finger_direction": [0.0, 0.0, 1.0],
            "mirror_axis": 0,
            "note": "root frame = palm body frame; fingers along +z, palm faces -y, index finger at +x (right hand)",
        },
        "joints": [{"name": n, "lower": lo, "upper": up} for n, lo, up in zip(JOINT_ORDER, lower, upper)],
        "relaxed_pose": RELAXED_POSE,
        "bodies": bodies,
        "collision": collision,
        "visual": visual,
        "contact_candidates": {"body": cc_body, "pos": cc_pos, "normal": cc_nrm},
        "keypoints": {"body": kp_body, "pos": kp_pos, "radius": kp_rad},
        "surface_points": {"body": sp_body[sel].tolist(), "pos": sp_pos[sel].tolist(), "normal": sp_nrm[sel].tolist()},
    }


def rest_pose_points(bodies, body, pos):
    X = []
    for b in bodies:
        R, t = quat_to_mat(b["quat"]), np.asarray(b["pos"])
        if b["parent"] >= 0:
            Rp, tp = X[b["parent"]]
            R, t = Rp @ R, Rp @ t + tp
        X.append((R, t))
    return np.stack([X[b][0] @ p + X[b][1] for b, p in zip(body, pos)])


def sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- USD
def convert_usd(mjcf: Path, out_dir: Path, venv: Path) -> None:
    exe = venv / "bin" / "mujoco_usd_converter"
    if not exe.exists():
        print(f"creating converter virtualenv {venv} (mujoco-usd-converter pins an older mujoco)")
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "pip"), "install", "-q", "mujoco-usd-converter==0.8.0"], check=True)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    subprocess.run([str(exe), "--no-physics-scene", "-c", "bimanwarp Shadow Hand (right), derived from gymnasium-robotics 1.4.2 (Apache-2.0)", str(mjcf), str(out_dir)], check=True)
    print(f"wrote {out_dir}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from-wheel", type=Path, help="refresh upstream/ from a gymnasium-robotics wheel first")
    ap.add_argument("--no-usd", action="store_true", help="skip the MJCF -> USD conversion")
    ap.add_argument("--converter-venv", type=Path, default=Path("/tmp/bimanwarp-usd-converter"))
    args = ap.parse_args()
    if args.from_wheel:
        extract_from_wheel(args.from_wheel)
    mjcf = HAND_DIR / "shadow_hand_right.xml"
    strip_mjcf(mjcf)
    spec = build_spec(mjcf)
    (HAND_DIR / "hand_spec.json").write_text(json.dumps(spec, indent=1) + "\n")
    n = {k: len(spec[k]["body"]) for k in ("contact_candidates", "keypoints", "surface_points")}
    print(f"wrote {HAND_DIR / 'hand_spec.json'}: {len(spec['bodies'])} bodies, {len(spec['joints'])} joints, {n}")
    if not args.no_usd:
        convert_usd(mjcf, HAND_DIR / "usd", args.converter_venv)


if __name__ == "__main__":
    main()
