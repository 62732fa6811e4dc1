"""USD scenes: find object prims in a stage, and write object stages.

Convention (documented in the README): an *object prim* is a prim that either has the
attribute ``bimanwarp:object = true`` or has ``UsdPhysics.RigidBodyAPI`` applied. Its geometry
is every ``UsdGeom.Mesh`` at or below it, with all transforms applied (so the prim's scale
counts), in metres by the stage's ``metersPerUnit``. The object frame has the stage's axes and
its origin at the object's centre of mass (``ObjectModel.offset`` is that centre in the stage). Optional attributes:

* ``physics:density`` (``UsdPhysics.MassAPI``) or ``bimanwarp:density`` -- kg/m^3
* ``bimanwarp:friction`` -- friction coefficient
* ``bimanwarp:diameter`` -- rescale the object to this diameter in metres
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import DEFAULT, ObjectConfig
from .errors import ObjectError, SceneError
from .objects import ObjectModel, make_object


@dataclass
class SceneObject:
    prim_path: str
    vertices: np.ndarray  # metres, object-prim frame
    faces: np.ndarray
    density: float | None
    friction: float | None
    diameter: float | None


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics  # noqa: F401
    except ImportError as e:  # pragma: no cover - usd-core is a dependency
        raise SceneError("USD support needs usd-core (pip install usd-core)") from e
    return Usd, UsdGeom, UsdPhysics, Sdf, Gf


def _attr(prim, name):
    a = prim.GetAttribute(name)
    if a and a.HasAuthoredValue():
        return a.Get()
    return None


def _is_object(prim, UsdPhysics) -> bool:
    return bool(_attr(prim, "bimanwarp:object")) or prim.HasAPI(UsdPhysics.RigidBodyAPI)


def _triangulate(counts: np.ndarray, indices: np.ndarray, path: str) -> np.ndarray:
    if np.any(counts < 3):
        raise SceneError(f"{path}: faceVertexCounts has faces with fewer than 3 vertices")
    if counts.sum() != len(indices):
        raise SceneError(f"{path}: faceVertexCounts sum ({counts.sum()}) != len(faceVertexIndices) ({len(indices)})")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [np.stack([indices[s] * np.ones(c - 2, int), indices[s + 1 : s + c - 1], indices[s + 2 : s + c]], 1) for s, c in zip(starts, counts)]
    return np.concatenate(tris).astype(np.int64)


def read_scene(path: str | Path) -> list[SceneObject]:
    """All object prims of a stage, in traversal order (see the module doc for the convention)."""
    Usd, UsdGeom, UsdPhysics, _, _ = _pxr()
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such USD file")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as e:
        raise SceneError(f"{path}: cannot open as a USD stage ({e})") from None
    if stage is None:
        raise SceneError(f"{path}: cannot open as a USD stage")
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    cache = UsdGeom.XformCache()
    objects: list[SceneObject] = []
    it = iter(Usd.PrimRange(stage.GetPseudoRoot()))
    for prim in it:
        if not _is_object(prim, UsdPhysics):
            continue
        it.PruneChildren()
        ppath = str(prim.GetPath())
        verts, faces, n = [], [], 0
        for sub in Usd.PrimRange(prim):
            if not sub.IsA(UsdGeom.Mesh):
                continue
            mesh = UsdGeom.Mesh(sub)
            pts = mesh.GetPointsAttr().Get()
            counts = mesh.GetFaceVertexCountsAttr().Get()
            idx = mesh.GetFaceVertexIndicesAttr().Get()
            spath = str(sub.GetPath())
            if pts is None or counts is None or idx is None or len(pts) == 0 or len(counts) == 0:
                raise SceneError(f"{spath}: mesh prim has no points or no faces")
            pts = np.asarray(pts, dtype=np.float64)
            idx = np.asarray(idx, dtype=np.int64)
            if idx.min() < 0 or idx.max() >= len(pts):
                raise SceneError(f"{spath}: faceVertexIndices out of range [0, {len(pts)})")
            tri = _triangulate(np.asarray(counts, dtype=np.int64), idx, spath)
            M = np.array(cache.GetLocalToWorldTransform(sub), dtype=np.float64)  # row-vector convention
            p = np.c_[pts, np.ones(len(pts))] @ M
            verts.append(p[:, :3] * mpu)
            faces.append(tri + n)
            n += len(pts)
        if not verts:
            raise SceneError(f"{ppath}: object prim has no UsdGeom.Mesh at or below it")
        density = _attr(prim, "physics:density")
        if density is None or density == 0:  # MassAPI's default 0 means "unset"
            density = _attr(prim, "bimanwarp:density")
        friction = _attr(prim, "bimanwarp:friction")
        diameter = _attr(prim, "bimanwarp:diameter")
        for k, v in (("density", density), ("friction", friction), ("diameter", diameter)):
            if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > (0 if k != "friction" else -1e-12)):
                raise SceneError(f"{ppath}: bimanwarp:{k} must be a positive number, got {v!r}")
        objects.append(SceneObject(ppath, np.concatenate(verts), np.concatenate(faces), density, friction, diameter))
    if not objects:
        raise SceneError(f"{path}: no object prims found (mark a prim with bimanwarp:object = true or UsdPhysics.RigidBodyAPI)")
    return objects


def load_scene_objects(path: str | Path, diameter: float | None = None, cfg: ObjectConfig = DEFAULT.objects) -> list[ObjectModel]:
    """Object prims of a stage as repaired, scaled :class:`ObjectModel` s (``diameter`` overrides)."""
    out = []
    for so in read_scene(path):
        name = so.prim_path.rsplit("/", 1)[-1]
        try:
            out.append(make_object(so.vertices, so.faces, name=name, diameter=diameter or so.diameter, density=so.density, friction=so.friction, cfg=cfg, source=f"{path}:{so.prim_path}"))
        except ObjectError as e:
            raise SceneError(f"{path}:{so.prim_path}: {e}") from None
    return out


def write_object_stage(path: str | Path, objects: list[tuple[str, np.ndarray, np.ndarray, dict]], meters_per_unit: float = 1.0) -> Path:
    """Write a stage with one object prim per (name, vertices, faces, attributes) entry."""
    Usd, UsdGeom, UsdPhysics, Sdf, _ = _pxr()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    root = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(root.GetPrim())
    for name, v, f, attrs in objects:
        xf = UsdGeom.Xform.Define(stage, f"/World/{name}")
        prim = xf.GetPrim()
        UsdPhysics.RigidBodyAPI.Apply(prim)
        prim.CreateAttribute("bimanwarp:object", Sdf.ValueTypeNames.Bool).Set(True)
        for k, val in attrs.items():
            if k == "density":
                UsdPhysics.MassAPI.Apply(prim).CreateDensityAttr().Set(float(val))
            else:
                prim.CreateAttribute(f"bimanwarp:{k}", Sdf.ValueTypeNames.Double).Set(float(val))
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{name}/mesh")
        mesh.CreatePointsAttr([tuple(map(float, p)) for p in np.asarray(v)])
        mesh.CreateFaceVertexCountsAttr([3] * len(f))
        mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(f).ravel()])
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        lo, hi = np.asarray(v).min(0), np.asarray(v).max(0)
        mesh.CreateExtentAttr([tuple(map(float, lo)), tuple(map(float, hi))])
    stage.GetRootLayer().Save()
    return path
