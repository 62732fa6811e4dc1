"""Where ``usd_assets/`` is, and the hand asset as data (joint order, limits, points).

Nothing outside this module and :mod:`bimanwarp.hand` knows it is a Shadow Hand: the hand is
the data of ``usd_assets/<hand>/hand_spec.json`` (written by ``tools/build_hand_assets.py``).
The spec describes the *right* hand; the left hand is derived by :meth:`HandSpec.mirrored`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import AssetError


def assets_dir() -> Path:
    """The ``usd_assets`` folder (source tree or installed package)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "usd_assets", here / "usd_assets"):
        if (cand / "shadow_hand").is_dir():
            return cand
    try:  # installed wheel: usd_assets is the package bimanwarp.usd_assets
        from importlib.resources import files

        cand = Path(str(files("bimanwarp.usd_assets")))
        if (cand / "shadow_hand").is_dir():
            return cand
    except ModuleNotFoundError:
        pass
    raise AssetError("cannot find bimanwarp's usd_assets folder (broken installation?)")


def demo_scene_path() -> Path:
    return assets_dir() / "scenes" / "demo.usda"


MIRROR = np.diag([-1.0, 1.0, 1.0])  # reflection through the hand's y-z plane (x -> -x)


def _mirror_quat(q: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of M R M for M = diag(-1, 1, 1)."""
    return q * np.array([1.0, 1.0, -1.0, -1.0])


@dataclass(frozen=True)
class PointSet:
    """Points attached to links: ``body`` index, position (and normal or radius) in the link frame."""

    body: np.ndarray  # (N,) int32
    pos: np.ndarray  # (N, 3) float64
    normal: np.ndarray | None = None  # (N, 3)
    radius: np.ndarray | None = None  # (N,)

    def __len__(self) -> int:
        return len(self.body)

    def mirrored(self) -> "PointSet":
        return replace(self, pos=self.pos @ MIRROR, normal=None if self.normal is None else self.normal @ MIRROR)


@dataclass(frozen=True)
class HandSpec:
    """One articulated hand: a tree of links with one hinge each (or none), as arrays."""

    name: str
    joint_names: list[str]
    joint_lower: np.ndarray  # (J,)
    joint_upper: np.ndarray  # (J,)
    relaxed_pose: np.ndarray  # (J,)
    body_names: list[str]
    body_parent: np.ndarray  # (NB,) int32, -1 = root (parents precede children)
    body_pos: np.ndarray  # (NB, 3) link frame in parent frame at q = 0
    body_quat: np.ndarray  # (NB, 4) w, x, y, z
    body_joint: np.ndarray  # (NB,) int32 joint index or -1
    joint_axis: np.ndarray  # (NB, 3) hinge axis in the link frame
    joint_pos: np.ndarray  # (NB, 3) hinge anchor in the link frame
    collision: list[dict]  # capsules (radius, half-length along z) and boxes (half extents)
    visual: list[dict]  # mesh file (relative to the hand folder), scale, frame in the link
    contact_candidates: PointSet
    keypoints: PointSet
    surface_points: PointSet
    palm_normal: np.ndarray
    folder: Path
    mirrored_flag: bool = False
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)

    @property
    def pose_dim(self) -> int:
        """translation (3) + rotation 6-D (6) + joints."""
        return 9 + self.n_joints

    def mirrored(self) -> "HandSpec":
        """The hand reflected through its y-z plane (x -> -x): the left hand of a right hand.

        Link offsets and points are reflected (p -> M p); link rotations become M R M and hinge
        axes -M a, so the same joint angle gives the reflected motion and the joint limits are
        unchanged. Collision capsules/boxes are symmetric, so only their frames change.
        """

        def geom(g: dict) -> dict:
            return {**g, "pos": list(MIRROR @ np.asarray(g["pos"])), "quat": list(_mirror_quat(np.asarray(g["quat"])))}

        return replace(
            self,
            body_pos=self.body_pos @ MIRROR,
            body_quat=_mirror_quat(self.body_quat),
            joint_axis=-(self.joint_axis @ MIRROR),
            joint_pos=self.joint_pos @ MIRROR,
            collision=[geom(g) for g in self.collision],
            visual=[{**geom(v), "mirror": not v.get("mirror", False)} for v in self.visual],
            contact_candidates=self.contact_candidates.mirrored(),
            keypoints=self.keypoints.mirrored(),
            surface_points=self.surface_points.mirrored(),
            palm_normal=MIRROR @ self.palm_normal,
            mirrored_flag=not self.mirrored_flag,
        )

    def joint_index(self, name: str) -> int:
        return self.joint_names.index(name)

    def body_index(self, name: str) -> int:
        return self.body_names.index(name)


def _points(d: dict) -> PointSet:
    return PointSet(
        body=np.asarray(d["body"], dtype=np.int32),
        pos=np.asarray(d["pos"], dtype=np.float64).reshape(-1, 3),
        normal=np.asarray(d["normal"], dtype=np.float64).reshape(-1, 3) if "normal" in d else None,
        radius=np.asarray(d["radius"], dtype=np.float64) if "radius" in d else None,
    )


@lru_cache(maxsize=8)
def load_hand_spec(name: str = "shadow_hand") -> HandSpec:
    """Load ``usd_assets/<name>/hand_spec.json`` (the right hand)."""
    folder = assets_dir() / name
    path = folder / "hand_spec.json"
    if not path.is_file():
        raise AssetError(f"hand asset {name!r} not found: {path} is missing (run tools/build_hand_assets.py)")
    try:
        d = json.loads(path.read_text())
        bodies = d["bodies"]
        spec = HandSpec(
            name=d["name"],
            joint_names=[j["name"] for j in d["joints"]],
            joint_lower=np.array([j["lower"] for j in d["joints"]]),
            joint_upper=np.array([j["upper"] for j in d["joints"]]),
            relaxed_pose=np.asarray(d["relaxed_pose"], dtype=np.float64),
            body_names=[b["name"] for b in bodies],
            body_parent=np.array([b["parent"] for b in bodies], dtype=np.int32),
            body_pos=np.array([b["pos"] for b in bodies]),
            body_quat=np.array([b["quat"] for b in bodies]),
            body_joint=np.array([b["joint"] for b in bodies], dtype=np.int32),
            joint_axis=np.array([b["axis"] for b in bodies]),
            joint_pos=np.array([b["joint_pos"] for b in bodies]),
            collision=d["collision"],
            visual=d["visual"],
            contact_candidates=_points(d["contact_candidates"]),
            keypoints=_points(d["keypoints"]),
            surface_points=_points(d["surface_points"]),
            palm_normal=np.asarray(d["frame"]["palm_normal"], dtype=np.float64),
            folder=folder,
            raw=d,
        )
    except (KeyError, TypeError, ValueError) as e:
        raise AssetError(f"hand asset {path} is malformed: {e!r}") from e
    if any(p >= i for i, p in enumerate(spec.body_parent)):
        raise AssetError(f"hand asset {path}: links must be listed parents first")
    if sorted(j for j in spec.body_joint if j >= 0) != list(range(spec.n_joints)):
        raise AssetError(f"hand asset {path}: every joint must drive exactly one link")
    return spec
