"""USD scenes: find object prims in a stage, and write object stages.

Convention (documented in the README): an *object prim* is a prim that either has the
attribute ``bimanwarp:object = true`` or has ``UsdPhysics.RigidBodyAPI`` applied (an authored
``bimanwarp:object = false`` excludes a rigid body). Its geometry is every ``UsdGeom.Mesh`` at or
below it, instance proxies included (instanceable references), with all transforms applied (so
the prim's scale counts), in metres by the stage's ``metersPerUnit``, read at the stage's start
time code (its earliest samples when it authors no time range). Faces of more than three
vertices are fan-triangulated where convex and ear-clipped (mapbox_earcut) where not. The object
frame is Z-up: a Y-up stage's points are turned +90 degrees about x (its +y becomes +z). Its origin
is the object's centre of mass (``ObjectModel.offset`` is that centre, in the Z-up stage frame).
Optional attributes:

* ``physics:density`` (``UsdPhysics.MassAPI``, in the stage's mass and length units:
  ``kilogramsPerUnit`` / ``metersPerUnit``^3 converts it) or ``bimanwarp:density`` (kg/m^3); or
  ``physics:mass`` (stage mass units; the schema lets it take precedence over density), turned
  into a density over the object's repaired volume
* ``bimanwarp:friction`` -- friction coefficient
* ``bimanwarp:diameter`` -- rescale the object to this diameter in metres
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import DEFAULT, ObjectConfig
from .device import host_device
from .errors import BimanwarpError, ObjectError, SceneError, relabelled
from .objects import Y_UP_TO_Z_UP, ObjectModel, make_object


@dataclass
class SceneObject:
    prim_path: str
    vertices: np.ndarray  # metres, object-prim frame
    faces: np.ndarray
    density: float | None  # kg/m^3
    friction: float | None
    diameter: float | None
    mass: float | None = None  # kg (physics:mass), where authored
    error: str | None = None  # read_scene(collect_errors=True): why this prim could not be read


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics  # noqa: F401
    except ImportError as e:  # pragma: no cover - usd-core is a dependency
        raise SceneError("USD support needs usd-core (pip install usd-core)") from e
    return Usd, UsdGeom, UsdPhysics, Sdf, Gf


def _attr(prim, name, time=None):
    a = prim.GetAttribute(name)
    if a and a.HasAuthoredValue():
        return a.Get() if time is None else a.Get(time)
    return None


def _is_object(prim, UsdPhysics) -> bool:
    flag = _attr(prim, "bimanwarp:object")
    return bool(flag) if flag is not None else prim.HasAPI(UsdPhysics.RigidBodyAPI)


def _triangulate(counts: np.ndarray, indices: np.ndarray, path: str, points: np.ndarray) -> np.ndarray:
    """Triangles of a USD face list over ``points``: triangles as they are; faces of more vertices
    fanned from their first vertex where convex, ear-clipped in their plane (mapbox_earcut) where
    not (a fan of a concave face folds over outside it)."""
    if np.any(counts < 3):
        raise SceneError(f"{path}: faceVertexCounts has faces with fewer than 3 vertices")
    if counts.sum() != len(indices):
        raise SceneError(f"{path}: faceVertexCounts sum ({counts.sum()}) != len(faceVertexIndices) ({len(indices)})")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = []
    for c in np.unique(counts):
        s0 = starts[counts == c]
        face = indices[s0[:, None] + np.arange(c)]  # (F, c) vertex ids of the faces with c vertices
        convex = np.ones(len(face), bool)
        if c > 3:
            convex = _convex_faces(points[face])
        k = np.arange(1, c - 1)
        fan = np.stack([np.repeat(face[convex, :1], c - 2, 1), face[convex][:, k], face[convex][:, k + 1]], -1)
        tris.append(fan.reshape(-1, 3))
        for f in face[~convex]:
            tris.append(_earclip(points[f], f, path))
    return np.concatenate(tris).astype(np.int64)


def _face_normals(p: np.ndarray) -> np.ndarray:
    """Newell normals of polygons (..., c, 3) (not normalized; length = twice the area)."""
    q = np.roll(p, -1, axis=-2)
    return np.cross(p, q).sum(-2)


def _convex_faces(p: np.ndarray) -> np.ndarray:
    """(F,) bool: polygon (F, c, 3) turns the same way as its normal at every vertex (convex)."""
    n = _face_normals(p)
    e = np.roll(p, -1, axis=1) - p
    turn = np.einsum("fck,fk->fc", np.cross(e, np.roll(e, -1, axis=1)), n)
    scale = np.linalg.norm(n, axis=1)[:, None] * np.linalg.norm(e, axis=2) ** 2 + 1e-300
    return np.all(turn >= -1e-12 * scale, axis=1)


def _earclip(p: np.ndarray, ids: np.ndarray, path: str) -> np.ndarray:
    """Ear-clipped triangles of one planar polygon (vertex positions p, ids), wound as the face."""
    try:
        import mapbox_earcut
    except ImportError as e:  # pragma: no cover - a dependency
        raise SceneError(f"{path}: a concave face needs mapbox_earcut to triangulate (pip install mapbox_earcut)") from e
    n = _face_normals(p)
    if not np.linalg.norm(n) > 0:
        raise SceneError(f"{path}: a face of {len(p)} vertices has no area")
    n = n / np.linalg.norm(n)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    uv = np.c_[p @ u, p @ np.cross(n, u)]  # in-plane coordinates, counter-clockwise about n
    t = np.asarray(mapbox_earcut.triangulate_float64(uv, np.array([len(p)], np.uint32)), np.int64).reshape(-1, 3)
    if len(t) != len(p) - 2:
        raise SceneError(f"{path}: a face of {len(p)} vertices could not be triangulated (self-crossing polygon?)")
    a, b, c = uv[t[:, 0]], uv[t[:, 1]], uv[t[:, 2]]
    cw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
    t[cw] = t[cw][:, ::-1]  # the face's own winding (counter-clockwise about its normal)
    return ids[t]


def _open_stage(path: Path):
    """Open a USD stage or raise one clear SceneError."""
    Usd = _pxr()[0]
    if path.is_dir():
        raise SceneError(f"{path}: is a folder, not a USD file (a folder of meshes: dataset --objects DIR)")
    if not path.is_file():
        raise SceneError(f"{path}: no such USD file")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as e:
        import re

        msgs = re.findall(r": '([^']+)'", str(e))  # USD's coded errors: keep their messages, one line
        raise SceneError(f"{path}: cannot open as a USD stage ({msgs[0] if msgs else ' '.join(str(e).split())})") from None
    if stage is None:
        raise SceneError(f"{path}: cannot open as a USD stage")
    return stage


def _time(stage, Usd):
    """The time the stage is read at: its start time code where it authors a time range, else
    the earliest time (time-sampled-only values give their first sample, not "no value")."""
    return Usd.TimeCode(stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange() else Usd.TimeCode.EarliestTime()


def read_scene(path: str | Path, collect_errors: bool = False) -> list[SceneObject]:
    """All object prims of a stage, in traversal order (see the module doc for the convention).

    A prim that cannot be read (no mesh, NaN points, a bad attribute) raises :class:`SceneError`;
    with ``collect_errors`` it comes back with empty geometry and the message in ``error`` (a
    dataset over the stage then records that object as failed and goes on with the others).
    """
    Usd, UsdGeom, UsdPhysics, _, _ = _pxr()
    path = Path(path)
    stage = _open_stage(path)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    kpu = float(UsdPhysics.GetStageKilogramsPerUnit(stage))
    rot = Y_UP_TO_Z_UP if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y else np.eye(3)
    t = _time(stage, Usd)
    cache = UsdGeom.XformCache(t)
    proxies = Usd.TraverseInstanceProxies()
    objects: list[SceneObject] = []
    it = iter(Usd.PrimRange.Stage(stage, proxies))
    for prim in it:
        if not _is_object(prim, UsdPhysics):
            continue
        it.PruneChildren()
        try:
            objects.append(_read_object_prim(prim, t, cache, mpu, kpu, rot, proxies))
        except SceneError as e:
            if not collect_errors:
                raise
            empty = np.zeros((0, 3))
            objects.append(SceneObject(str(prim.GetPath()), empty, empty.astype(np.int64), None, None, None, error=str(e)))
    if not objects:
        raise SceneError(f"{path}: no object prims found (mark a prim with bimanwarp:object = true or UsdPhysics.RigidBodyAPI)")
    return objects


def _read_object_prim(prim, t, cache, mpu: float, kpu: float, rot: np.ndarray, proxies) -> SceneObject:
    """One object prim's meshes (metres, Z up, in the stage frame) and attributes (SI units)."""
    Usd, UsdGeom = _pxr()[:2]
    ppath = str(prim.GetPath())
    verts, faces, n = [], [], 0
    for sub in Usd.PrimRange(prim, proxies):
        if not sub.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(sub)
        pts = mesh.GetPointsAttr().Get(t)
        counts = mesh.GetFaceVertexCountsAttr().Get(t)
        idx = mesh.GetFaceVertexIndicesAttr().Get(t)
        spath = str(sub.GetPath())
        if pts is None or counts is None or idx is None or len(pts) == 0 or len(counts) == 0 or len(idx) == 0:
            raise SceneError(f"{spath}: mesh prim has no points or no faces")
        pts = np.asarray(pts, dtype=np.float64)
        if not np.all(np.isfinite(pts)):
            raise SceneError(f"{spath}: {int((~np.isfinite(pts)).any(1).sum())} points with NaN or inf coordinates")
        idx = np.asarray(idx, dtype=np.int64)
        if idx.min() < 0 or idx.max() >= len(pts):
            raise SceneError(f"{spath}: faceVertexIndices out of range [0, {len(pts)})")
        M = np.array(cache.GetLocalToWorldTransform(sub), dtype=np.float64)  # row-vector convention
        p = (np.c_[pts, np.ones(len(pts))] @ M)[:, :3] * mpu @ rot
        tri = _triangulate(np.asarray(counts, dtype=np.int64), idx, spath, p)
        verts.append(p)
        faces.append(tri + n)
        n += len(pts)
    if not verts:
        raise SceneError(f"{ppath}: object prim has no UsdGeom.Mesh at or below it")
    density, dname = _attr(prim, "physics:density", t), "physics:density"
    if density is None or density == 0:  # MassAPI's default 0 means "unset"
        density, dname = _attr(prim, "bimanwarp:density", t), "bimanwarp:density"
    elif isinstance(density, (int, float)):
        density = float(f"{float(density) * kpu / mpu**3:.7g}")  # stage units -> kg/m^3, to the float attribute's 7 digits
    mass = _attr(prim, "physics:mass", t)
    mass = None if mass is None or mass == 0 else (float(f"{float(mass) * kpu:.7g}") if isinstance(mass, (int, float)) else mass)
    friction = _attr(prim, "bimanwarp:friction", t)
    diameter = _attr(prim, "bimanwarp:diameter", t)
    for k, v in ((dname, density), ("physics:mass", mass), ("bimanwarp:friction", friction), ("bimanwarp:diameter", diameter)):
        if v is not None and not (isinstance(v, (int, float)) and np.isfinite(v) and v > (0 if k != "bimanwarp:friction" else -1e-12)):
            raise SceneError(f"{ppath}: {k} must be a positive number, got {v!r}")
    return SceneObject(ppath, np.concatenate(verts), np.concatenate(faces), density, friction, diameter, mass)


def scene_object_names(scene: list[SceneObject], where) -> list[str]:
    """The objects' names (file-safe, as dataset shards need): each prim's leaf name, or where two
    share one, its path with ``_`` for ``/`` (``/World/a/ball`` -> ``World_a_ball``)."""
    from .library import _unique, safe_name

    return _unique([safe_name(o.prim_path.rsplit("/", 1)[-1]) for o in scene],
                   [safe_name(o.prim_path.strip("/").replace("/", "_")) for o in scene], str(where), [o.prim_path for o in scene])


def scene_object(so: SceneObject, name: str, diameter: float | None = None, density: float | None = None, friction: float | None = None,
                 cfg: ObjectConfig = DEFAULT.objects, source: str = "", make=make_object) -> ObjectModel:
    """An object prim as a repaired, scaled :class:`ObjectModel`: ``diameter``/``density``/``friction``
    override the prim's attributes; ``physics:mass`` (no density given or authored) becomes the
    density over the repaired volume as authored, so rescaling keeps the material. ``make``:
    :func:`~bimanwarp.objects.make_object` or a cached equivalent of its signature."""
    if so.error is not None:
        raise SceneError(so.error)
    try:
        o = make(so.vertices, so.faces, name=name, diameter=diameter if diameter is not None else so.diameter,
                 density=density if density is not None else so.density, friction=friction if friction is not None else so.friction,
                 cfg=cfg, source=source)
    except ObjectError as e:  # "stage.usda:/World/pot: <what>", not also the object's name before it
        raise SceneError(relabelled(e, name, source)) from None
    if density is None and so.density is None and so.mass is not None:
        o.density = so.mass / (o.volume / o.scale**3)
    return o


def load_scene_objects(path: str | Path, diameter: float | None = None, cfg: ObjectConfig = DEFAULT.objects,
                       select: str | None = None, density: float | None = None, friction: float | None = None) -> list[ObjectModel]:
    """Object prims of a stage as repaired, scaled :class:`ObjectModel` s.

    ``diameter``, ``density`` (kg/m^3), ``friction`` override the prims' attributes. ``select``: only
    the object of this name (:func:`scene_object_names`) or prim path -- the others are neither read
    through nor repaired, so a bad prim elsewhere does not stop it.
    """
    scene = read_scene(path, collect_errors=True)
    names = scene_object_names(scene, path)
    pairs = list(zip(scene, names))
    if select is not None:
        pairs = [(so, n) for so, n in pairs if select in (n, so.prim_path)][:1]
        if not pairs:
            raise SceneError(f"{path}: no object named {select!r} (have: {', '.join(names)})")
    return [scene_object(so, n, diameter, density, friction, cfg, f"{path}:{so.prim_path}") for so, n in pairs]


def _init_world(stage, meters_per_unit: float = 1.0):
    """Z up, ``meters_per_unit``, and a ``/World`` Xform as the default prim (returned)."""
    from pxr import UsdGeom

    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    return world


def _export(layer, path: Path) -> Path:
    """Write an in-memory layer to ``path`` (a stage open on an earlier file there is refreshed,
    not in the way: building on ``Usd.Stage.CreateNew`` fails while one is open)."""
    from pxr import Sdf

    path.parent.mkdir(parents=True, exist_ok=True)
    if not layer.Export(str(path)):
        raise BimanwarpError(f"{path}: cannot write the USD file")
    old = Sdf.Layer.Find(str(path))
    if old is not None:  # a stale copy of an earlier file at this path is still open: refresh it
        old.Reload(force=True)
    return path


def write_object_stage(path: str | Path, objects: list[tuple[str, np.ndarray, np.ndarray, dict]], meters_per_unit: float = 1.0) -> Path:
    """Write a stage with one object prim per (name, vertices, faces, attributes) entry: vertices
    in the stage's units (``meters_per_unit`` metres each), attributes ``density`` (kg/m^3, written as
    ``physics:density`` in the stage's units) or any other number (``bimanwarp:<key>``). A name that is no
    USD identifier is made one (``Tf.MakeValidIdentifier``); two entries of one prim name are refused."""
    Usd, UsdGeom, UsdPhysics, Sdf, _ = _pxr()
    from pxr import Tf

    path = Path(path)
    prims = [Tf.MakeValidIdentifier(str(name)) for name, *_ in objects]
    dup = sorted({n for n in prims if prims.count(n) > 1})
    if dup:
        raise SceneError(f"{path}: several objects would be the prim /World/{dup[0]}; give them distinct names")
    layer = Sdf.Layer.CreateAnonymous(path.name)
    stage = Usd.Stage.Open(layer)
    _init_world(stage, meters_per_unit)
    kpu = float(UsdPhysics.GetStageKilogramsPerUnit(stage))
    for prim_name, (name, v, f, attrs) in zip(prims, objects):
        v = np.asarray(v, dtype=np.float64)
        xf = UsdGeom.Xform.Define(stage, f"/World/{prim_name}")
        prim = xf.GetPrim()
        UsdPhysics.RigidBodyAPI.Apply(prim)
        prim.CreateAttribute("bimanwarp:object", Sdf.ValueTypeNames.Bool).Set(True)
        for k, val in attrs.items():
            if k == "density":
                UsdPhysics.MassAPI.Apply(prim).CreateDensityAttr().Set(float(val) * meters_per_unit**3 / kpu)
            else:
                prim.CreateAttribute(f"bimanwarp:{k}", Sdf.ValueTypeNames.Double).Set(float(val))
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{prim_name}/mesh")
        mesh.CreatePointsAttr([tuple(map(float, p)) for p in v])
        mesh.CreateFaceVertexCountsAttr([3] * len(f))
        mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(f).ravel()])
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        lo, hi = v.min(0), v.max(0)
        mesh.CreateExtentAttr([tuple(map(float, lo)), tuple(map(float, hi))])
    return _export(layer, path)


# ----------------------------------------------------------------------------- grasp stages
from typing import TYPE_CHECKING  # noqa: E402

if TYPE_CHECKING:  # pragma: no cover
    from .grasps import GraspSet
    from .hand import HandPair

#: the suffixes of the stages bimanwarp writes (grasp stages, recordings)
STAGE_SUFFIXES = (".usda", ".usdc", ".usd")
GRASP_FORMAT = "bimanwarp.grasps/1"
GRASP_LAYOUTS = ("timeline", "grid")
OBJECT_PATH, PROTOTYPES_PATH, GRASPS_PATH = "/World/object", "/World/Prototypes", "/World/grasps"


def _define_mesh(stage, path: str, v: np.ndarray, f: np.ndarray):
    """A triangle mesh (right-handed winding, no subdivision, authored extent)."""
    from pxr import UsdGeom, Vt

    v = np.ascontiguousarray(v, dtype=np.float32)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(f, dtype=np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([v.min(0), v.max(0)])))
    return mesh


def _hand_prototypes(stage, spec, side: str) -> list[tuple[int, str, str, dict]]:
    """Define one prototype mesh per distinct visual mesh of a hand; (body, name, prototype path, entry) per visual."""
    from pxr import Tf

    from .hand import visual_meshes

    protos: dict[tuple, str] = {}
    out = []
    for vis, vm in zip(spec.visual, visual_meshes(spec)):  # the left hand's meshes come reflected (x -> -x)
        key = vm.key
        if key not in protos:
            name = Tf.MakeValidIdentifier(f"{side}_{vis.get('mesh', Path(vis['file']).stem)}")
            while f"{PROTOTYPES_PATH}/{name}" in protos.values():
                name += "_"
            protos[key] = f"{PROTOTYPES_PATH}/{name}"
            _define_mesh(stage, protos[key], vm.vertices, vm.faces)
        out.append((int(vis["body"]), Tf.MakeValidIdentifier(vis.get("name", f"visual{len(out)}")), protos[key], vis))
    return out


def _posed_hand(stage, root: str, spec, visuals) -> list:
    """Link Xforms ``root/<body>`` (translate + orient ops, returned, values unset) holding references to the visual prototypes."""
    from pxr import Gf, UsdGeom

    ops = []
    UsdGeom.Xform.Define(stage, root)
    for k, body in enumerate(spec.body_names):
        xf = UsdGeom.Xform.Define(stage, f"{root}/{body}")
        ops.append((xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble), xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)))
        for b, name, proto, vis in visuals:
            if b != k:
                continue
            prim = stage.DefinePrim(f"{root}/{body}/{name}")  # typeless: the reference makes it a Mesh
            prim.GetReferences().AddInternalReference(proto)
            g = UsdGeom.Xformable(prim)
            if np.any(np.asarray(vis["pos"], dtype=float) != 0):
                g.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, vis["pos"])))
            w, x, y, z = map(float, vis["quat"])
            if (w, abs(x), abs(y), abs(z)) != (1.0, 0.0, 0.0, 0.0):
                g.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(w, x, y, z))
    return ops


def write_grasps(path: str | Path, grasps: "GraspSet", hands: "HandPair | None" = None, layout: str = "timeline", spacing: float | None = None) -> Path:
    """Write a GraspSet as a browsable USD stage (z up, metres, defaultPrim ``/World``).

    Prims (``<body>`` = ``HandSpec.body_names``, ``<visual>`` = the ``name`` of a ``HandSpec.visual`` entry):

    * ``/World/object`` -- the object mesh in its frame, ``bimanwarp:object = true`` (so
      :func:`read_scene` finds it) with ``bimanwarp:density`` / ``bimanwarp:friction``; invisible
      in the grid layout, where each grasp shows its own reference to it.
    * ``/World/Prototypes`` (an ``over``: never drawn) -- each visual mesh once, in its own frame
      and metres: ``right_<mesh>`` and the reflected ``left_<mesh>`` (x -> -x, winding flipped).
    * ``/World/grasps`` -- the data (custom attributes): ``bimanwarp:format``, ``bimanwarp:layout``,
      ``bimanwarp:pose`` (float[B*62]) + ``bimanwarp:poseShape`` (int2), ``bimanwarp:contacts``
      (int[B*8]) + ``bimanwarp:contactsShape``, ``bimanwarp:energy`` (float[B]),
      ``bimanwarp:energy:<term>`` per term, ``bimanwarp:meta`` (JSON), ``bimanwarp:objectName``,
      ``bimanwarp:objectDensity``, ``bimanwarp:objectFriction``, ``bimanwarp:objectScale``.
    * ``layout="timeline"``: ``/World/grasps/timeline/{right,left}/<body>`` link Xforms whose
      translate/orient ops are time-sampled, time code ``i`` = grasp ``i`` (start 0, end B-1,
      4 time codes per second), plus time-sampled ``bimanwarp:graspIndex`` / ``bimanwarp:graspEnergy``
      on ``/World/grasps/timeline``.
    * ``layout="grid"``: ``/World/grasps/g0000 ...`` translated on a square grid in the x-y plane
      (``spacing`` metres, default 2.5 object diameters), each with ``object`` (a reference to
      ``/World/object``, ``bimanwarp:object = false``) and ``{right,left}/<body>``.

    Each link Xform ``<body>`` holds the link's transform in the object frame from
    ``HandPair.forward(pose).body_tf`` (translate + orient ops, double) and ``<visual>`` prims that
    reference a prototype (so the meshes are stored once), placed by the visual's pos/quat.
    ``.usda`` (text), ``.usdc`` or ``.usd`` (binary); nothing else is written.
    """
    from pxr import Sdf, Usd, UsdGeom, Gf, Vt

    from .grasps import GraspSet
    from .hand import SIDES, HandPair
    from .objects import diameter_of

    if not isinstance(grasps, GraspSet):
        raise BimanwarpError(f"write_grasps needs a GraspSet, got {type(grasps).__name__}")
    if layout not in GRASP_LAYOUTS:
        raise BimanwarpError(f"unknown grasp stage layout {layout!r} (choose from {', '.join(GRASP_LAYOUTS)})")
    path = Path(path)
    if path.suffix not in STAGE_SUFFIXES:
        raise BimanwarpError(f"{path}: a grasp stage must end in .usda, .usd or .usdc")
    B = len(grasps)
    if B == 0:
        raise BimanwarpError("write_grasps: the GraspSet is empty")
    hands = hands or HandPair(device=host_device())
    if hands.pose_dim != grasps.pose.shape[1]:
        raise BimanwarpError(f"the hand pair has pose_dim {hands.pose_dim}, the grasps {grasps.pose.shape[1]}")
    tf = hands.forward(grasps.pose, points=()).body_tf.numpy().astype(np.float64)  # (B, 2, NB, 7) p, q(xyzw)

    layer = Sdf.Layer.CreateAnonymous("grasps.usda")
    stage = Usd.Stage.Open(layer)
    _init_world(stage)
    layer.documentation = f"bimanwarp grasp stage ({GRASP_FORMAT}, layout {layout}, {B} grasps of {grasps.object_name!r})"

    obj = _define_mesh(stage, OBJECT_PATH, grasps.object_vertices, grasps.object_faces).GetPrim()
    obj.CreateAttribute("bimanwarp:object", Sdf.ValueTypeNames.Bool).Set(True)
    obj.CreateAttribute("bimanwarp:density", Sdf.ValueTypeNames.Double).Set(grasps.object_density)
    obj.CreateAttribute("bimanwarp:friction", Sdf.ValueTypeNames.Double).Set(grasps.object_friction)

    visuals = [_hand_prototypes(stage, h.spec, side) for h, side in zip(hands.hands, SIDES)]
    stage.GetPrimAtPath(PROTOTYPES_PATH).SetSpecifier(Sdf.SpecifierOver)  # stored, referenced, never drawn

    gp = UsdGeom.Xform.Define(stage, GRASPS_PATH).GetPrim()
    T = Sdf.ValueTypeNames

    def put(name: str, typ, value):
        gp.CreateAttribute(f"bimanwarp:{name}", typ, custom=True).Set(value)

    put("format", T.String, GRASP_FORMAT)
    put("layout", T.String, layout)
    put("pose", T.FloatArray, Vt.FloatArray.FromNumpy(np.ascontiguousarray(grasps.pose).ravel()))
    put("poseShape", T.Int2, Gf.Vec2i(*grasps.pose.shape))
    put("contacts", T.IntArray, Vt.IntArray.FromNumpy(np.ascontiguousarray(grasps.contacts).ravel()))
    put("contactsShape", T.Int2, Gf.Vec2i(*grasps.contacts.shape))
    put("energy", T.FloatArray, Vt.FloatArray.FromNumpy(grasps.energy))
    for k, v in grasps.terms.items():
        put(f"energy:{k}", T.FloatArray, Vt.FloatArray.FromNumpy(v))
    put("meta", T.String, grasps.meta_json())
    put("objectName", T.String, grasps.object_name)
    for k in ("density", "friction", "scale"):
        put(f"object{k.title()}", T.Double, float(getattr(grasps, f"object_{k}")))

    def pq(b: int, h: int, k: int):
        x = tf[b, h, k]
        return Gf.Vec3d(*x[:3]), Gf.Quatd(x[6], x[3], x[4], x[5])

    if layout == "timeline":
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(B - 1)
        stage.SetTimeCodesPerSecond(4)
        stage.SetFramesPerSecond(4)
        root = f"{GRASPS_PATH}/timeline"
        tl = UsdGeom.Xform.Define(stage, root).GetPrim()
        idx_attr = tl.CreateAttribute("bimanwarp:graspIndex", T.Int, custom=True)
        e_attr = tl.CreateAttribute("bimanwarp:graspEnergy", T.Float, custom=True)
        ops = [_posed_hand(stage, f"{root}/{side}", h.spec, vis) for h, side, vis in zip(hands.hands, SIDES, visuals)]
        with Sdf.ChangeBlock():  # plain Sdf time samples: fast for large B
            for b in range(B):
                layer.SetTimeSample(idx_attr.GetPath(), b, b)
                layer.SetTimeSample(e_attr.GetPath(), b, float(grasps.energy[b]))
                for h, hops in enumerate(ops):
                    for k, (t_op, r_op) in enumerate(hops):
                        p, q = pq(b, h, k)
                        layer.SetTimeSample(t_op.GetAttr().GetPath(), b, p)
                        layer.SetTimeSample(r_op.GetAttr().GetPath(), b, q)
    else:
        s = 2.5 * diameter_of(grasps.object_vertices) if spacing is None else float(spacing)
        if not np.isfinite(s) or s < 0:
            raise BimanwarpError(f"grid spacing must be a non-negative number, got {spacing!r}")
        put("spacing", T.Double, s)
        UsdGeom.Imageable(obj).CreateVisibilityAttr(UsdGeom.Tokens.invisible)
        n, width = int(np.ceil(np.sqrt(B))), max(4, len(str(B - 1)))
        cells = [f"{GRASPS_PATH}/g{b:0{width}d}" for b in range(B)]
        cell = UsdGeom.Xform.Define(stage, cells[0])  # cell 0 by the Usd API, the others are Sdf copies of it
        cell.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        cell.GetPrim().CreateAttribute("bimanwarp:graspIndex", T.Int, custom=True)
        inst = stage.DefinePrim(f"{cells[0]}/object")
        inst.GetReferences().AddInternalReference(OBJECT_PATH)
        inst.CreateAttribute("bimanwarp:object", T.Bool).Set(False)
        UsdGeom.Imageable(inst).CreateVisibilityAttr(UsdGeom.Tokens.inherited)
        for h, side in enumerate(SIDES):
            _posed_hand(stage, f"{cells[0]}/{side}", hands.hands[h].spec, visuals[h])
        with Sdf.ChangeBlock():
            for b, root in enumerate(cells):
                if b and not Sdf.CopySpec(layer, cells[0], layer, root):
                    raise BimanwarpError(f"cannot copy the grid cell prim to {root}")
                layer.GetAttributeAtPath(f"{root}.xformOp:translate").default = Gf.Vec3d((b % n) * s, (b // n) * s, 0.0)
                layer.GetAttributeAtPath(f"{root}.bimanwarp:graspIndex").default = b
                for h, side in enumerate(SIDES):
                    for k, body in enumerate(hands.hands[h].spec.body_names):
                        p, q = pq(b, h, k)
                        layer.GetAttributeAtPath(f"{root}/{side}/{body}.xformOp:translate").default = p
                        layer.GetAttributeAtPath(f"{root}/{side}/{body}.xformOp:orient").default = q

    return _export(layer, path)


def _bimanwarp_prim(path: Path, prim_path: str, fmt: str, what: str):
    """(stage, prim, get) of a stage bimanwarp wrote: ``prim_path`` must carry ``bimanwarp:format``
    = ``fmt``; ``get(name)`` reads attribute ``bimanwarp:<name>`` or raises SceneError naming it."""
    stage = _open_stage(path)
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or _attr(prim, "bimanwarp:format") != fmt:
        raise SceneError(f"{path}: not a bimanwarp {what} (no {prim_path} prim with bimanwarp:format = {fmt!r})")

    def get(name: str):
        v = _attr(prim, f"bimanwarp:{name}")
        if v is None:
            raise SceneError(f"{path}:{prim_path}: missing attribute bimanwarp:{name}")
        return v

    return stage, prim, get


def read_grasps(path: str | Path) -> "GraspSet":
    """Rebuild the GraspSet from a stage written by :func:`write_grasps` (SceneError otherwise)."""
    import json

    from pxr import UsdGeom

    from .grasps import ENERGY_TERMS, GraspSet

    path = Path(path)
    stage, gp, get = _bimanwarp_prim(path, GRASPS_PATH, GRASP_FORMAT, "grasp stage")

    def array(name: str, dtype, shape=None) -> np.ndarray:
        a = np.asarray(get(name), dtype=dtype)
        if shape is None:
            return a
        shape = tuple(int(s) for s in get(shape))
        if int(np.prod(shape)) != a.size:
            raise SceneError(f"{path}:{GRASPS_PATH}: bimanwarp:{name} has {a.size} values, not {shape}")
        return a.reshape(shape)

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(OBJECT_PATH))
    if not mesh:
        raise SceneError(f"{path}: grasp stage has no object mesh {OBJECT_PATH}")
    pts, counts, idx = (a.Get() for a in (mesh.GetPointsAttr(), mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()))
    if pts is None or counts is None or idx is None or np.any(np.asarray(counts) != 3) or len(idx) != 3 * len(counts):
        raise SceneError(f"{path}:{OBJECT_PATH}: the object mesh must be triangles with points")
    try:
        meta = json.loads(get("meta"))
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}:{GRASPS_PATH}: bimanwarp:meta is not JSON ({e})") from None
    try:
        return GraspSet(
            pose=array("pose", np.float32, "poseShape"),
            contacts=array("contacts", np.int32, "contactsShape"),
            energy=array("energy", np.float32),
            terms={k: np.asarray(v, np.float32) for k in ENERGY_TERMS if (v := _attr(gp, f"bimanwarp:energy:{k}")) is not None},
            object_name=get("objectName"),
            object_vertices=np.asarray(pts, dtype=np.float64),
            object_faces=np.asarray(idx, dtype=np.int32).reshape(-1, 3),
            object_density=get("objectDensity"),
            object_friction=get("objectFriction"),
            object_scale=get("objectScale"),
            meta=meta,
        )
    except BimanwarpError as e:
        raise SceneError(f"{path}: inconsistent grasp stage: {e}") from None


def check_usd(path: str | Path) -> list[str]:
    """Problems found in a stage: every registered ``UsdValidation`` validator (errors and warnings;
    the successor of ``UsdUtils.ComplianceChecker``), the ComplianceChecker itself where this
    usd-core still ships it (errors and failed checks), and authored mesh extents that do not
    match the points. Empty list = compliant."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    out: list[str] = []
    try:
        from pxr import UsdValidation as V

        ctx = V.ValidationContext(V.ValidationRegistry().GetOrLoadAllValidators())
        bad = (V.ValidationErrorType.Error, V.ValidationErrorType.Warn)
        out += [e.GetErrorAsString() for e in ctx.Validate(stage) if e.GetType() in bad]
    except ImportError:  # pragma: no cover - older usd-core
        pass
    try:
        from pxr.UsdUtils.complianceChecker import ComplianceChecker
    except ImportError:
        ComplianceChecker = None
    if ComplianceChecker is not None:  # pragma: no cover - usd-core < 26 only
        cc = ComplianceChecker(arkit=False, skipARKitRootLayerCheck=True, rootPackageOnly=False, skipVariants=False, verbose=False)
        cc.CheckCompliance(str(path))
        out += [f"ComplianceChecker: {m}" for m in (*cc.GetErrors(), *cc.GetFailedChecks())]
    for prim in Usd.PrimRange.Stage(stage, Usd.PrimAllPrimsPredicate):
        if prim.IsA(UsdGeom.Mesh):
            ext = UsdGeom.Mesh(prim).GetExtentAttr().Get()
            want = UsdGeom.Boundable.ComputeExtentFromPlugins(UsdGeom.Boundable(prim), Usd.TimeCode.Default())
            if ext is None or want is None or not np.allclose(np.asarray(ext), np.asarray(want), atol=1e-6):
                out.append(f"{prim.GetPath()}: authored extent {ext} != computed {want}")
    return out


def write_grasp_arrays(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Add per-grasp arrays to a grasp stage as ``bimanwarp:<key>`` attributes of ``/World/grasps``
    (e.g. validation results: ``valid:success``); arrays of more than one dimension are stored
    flat with a ``<key>Shape`` int2 attribute beside them."""
    from pxr import Gf, Sdf

    path = Path(path)
    stage = _open_stage(path)
    prim = stage.GetPrimAtPath(GRASPS_PATH)
    if not prim:
        raise SceneError(f"{path}: not a bimanwarp grasp stage (no {GRASPS_PATH})")
    T = Sdf.ValueTypeNames
    shape = _attr(prim, "bimanwarp:poseShape")
    if shape is None:
        raise SceneError(f"{path}: not a bimanwarp grasp stage (no bimanwarp:poseShape on {GRASPS_PATH})")
    n = int(shape[0])
    for k, v in arrays.items():
        v = np.asarray(v)
        if v.ndim == 0 or len(v) != n:
            raise BimanwarpError(f"{path}: array {k!r} has {v.shape[0] if v.ndim else 'no'} rows, the stage {n} grasps")
        if v.dtype.kind in "OSU":  # strings, also as Python objects
            v = v.astype(str)
        if v.ndim != 1:
            v = v.reshape(len(v), -1)
            prim.CreateAttribute(f"bimanwarp:{k}Shape", T.Int2, custom=True).Set(Gf.Vec2i(*(int(x) for x in v.shape)))
            v = v.ravel()
        elif prim.HasAttribute(f"bimanwarp:{k}Shape"):  # a 2-D value of this key written before
            prim.RemoveProperty(f"bimanwarp:{k}Shape")
        typ = (T.BoolArray if v.dtype == bool else T.IntArray if np.issubdtype(v.dtype, np.integer)
               else T.StringArray if v.dtype.kind == "U" else T.DoubleArray)
        prim.CreateAttribute(f"bimanwarp:{k}", typ, custom=True).Set(v.tolist())
    stage.GetRootLayer().Save()
    return path


# ----------------------------------------------------------------------------- lift-test recordings
RECORDING_FORMAT = "bimanwarp.recording/1"
RECORDING_PATH = "/World/recording"
_AXIS_NAMES = {(-1, 0, 0): "-x", (1, 0, 0): "+x", (0, -1, 0): "-y", (0, 1, 0): "+y", (0, 0, -1): "-z", (0, 0, 1): "+z"}


def trial_name(direction) -> str:
    """``"-x"`` ... ``"+z"`` for the six axis directions, ``"(dx, dy, dz)"`` (3 decimals) otherwise."""
    d = np.asarray(direction, dtype=np.float64)
    key = tuple(int(round(x)) for x in d)
    if key in _AXIS_NAMES and np.allclose(d, key, atol=1e-9):
        return _AXIS_NAMES[key]
    return "(" + ", ".join(f"{x:.3f}" for x in d) + ")"


def _quat_z_to(d: np.ndarray):
    """Gf.Quatd turning +z onto the unit vector d."""
    from pxr import Gf

    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ d)
    if c < -1 + 1e-9:
        return Gf.Quatd(0.0, 1.0, 0.0, 0.0)
    q = np.r_[1.0 + c, np.cross(z, d)]
    q /= np.linalg.norm(q)
    return Gf.Quatd(*map(float, q))


def _load_arrow(stage, root: str, direction: np.ndarray, base, length: float) -> None:
    """An arrow (cylinder shaft + cone head along the Xform's +z, turned onto ``direction``) at ``base``."""
    from pxr import Gf, Usd, UsdGeom

    xf = UsdGeom.Xform.Define(stage, root)
    xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, base)))
    xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(_quat_z_to(direction))
    r, head = 0.04 * length, 0.3 * length
    shaft = UsdGeom.Cylinder.Define(stage, f"{root}/shaft")
    shaft.CreateRadiusAttr(r)
    shaft.CreateHeightAttr(length - head)
    shaft.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(0.0, 0.0, (length - head) / 2 - length / 2))
    cone = UsdGeom.Cone.Define(stage, f"{root}/head")
    cone.CreateRadiusAttr(2.5 * r)
    cone.CreateHeightAttr(head)
    cone.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(0.0, 0.0, length / 2 - head / 2))
    for g in (shaft, cone):
        g.CreateDisplayColorAttr([Gf.Vec3f(0.9, 0.1, 0.1)])
        g.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(g, Usd.TimeCode.Default()))


def write_recording(path: str | Path, grasps: "GraspSet", index: int, trajectory: np.ndarray, body_labels, trial_names=None,
                    fps: float = 60.0, hands: "HandPair | None" = None, directions=None, spacing: float | None = None) -> Path:
    """Write the lift-test motion of grasp ``index`` (from :func:`bimanwarp.validate.record_grasp` or
    ``LiftTest.run(..., record=[i])``) as a time-sampled USD stage to watch why it slipped.

    ``trajectory``: (steps + 1, T, bodies, 7) or (steps + 1, 1, T, bodies, 7), poses (p, quat x y z
    w) in the object frame per control step and trial; ``body_labels``: the LiftTest body labels
    (``right/<link>``, ``left/<link>``, ``object``); ``directions`` (T, 3): the trials' gravity /
    force directions (default: the protocol's -x, +x, -y, +y, -z, +z); ``trial_names`` default
    :func:`trial_name` of them.

    Stage: z up, metres, defaultPrim ``/World``; time code = control step (start 0, end steps,
    ``fps`` time codes and frames per second: 60 = real time at the protocol's control rate).

    * ``/World/Prototypes`` (an ``over``) -- the object mesh (``object``) and each hand visual
      mesh once, as in :func:`write_grasps`.
    * ``/World/recording`` -- ``bimanwarp:format`` (``bimanwarp.recording/1``), ``:graspIndex``,
      ``:objectName``, ``:pose`` (float[62]), ``:trialNames``, ``:directions`` (float3[T]),
      ``:displacement`` / ``:rotation`` (double[T], at the last step, m / rad), ``:steps``,
      ``:spacing``.
    * ``/World/recording/trial<k>`` -- one Xform per trial, translated ``k * spacing`` along x
      (default 2.5 object diameters), with ``bimanwarp:trial`` (the name), ``bimanwarp:loadDirection``
      (float3, object frame), time-sampled ``bimanwarp:displacement`` (m from t = 0), and
      children ``object`` (time-sampled translate + orient; ``mesh`` references the prototype),
      ``right/<body>`` and ``left/<body>`` (time-sampled translate + orient, visuals referencing
      the prototypes) and ``load`` (a red arrow along the direction, above the object).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from .config import TRIAL_DIRECTIONS
    from .grasps import GraspSet
    from .hand import SIDES, HandPair
    from .objects import diameter_of

    if not isinstance(grasps, GraspSet):
        raise BimanwarpError(f"write_recording needs a GraspSet, got {type(grasps).__name__}")
    path = Path(path)
    if path.suffix not in STAGE_SUFFIXES:
        raise BimanwarpError(f"{path}: a recording stage must end in .usda, .usd or .usdc")
    if not 0 <= int(index) < len(grasps):
        raise BimanwarpError(f"write_recording: grasp index must be in [0, {len(grasps)}), got {index}")
    index = int(index)
    tr = np.asarray(trajectory, dtype=np.float64)
    if tr.ndim == 5:
        if tr.shape[1] != 1:
            raise BimanwarpError(f"write_recording: the trajectory holds {tr.shape[1]} grasps, pass one (trajectory[:, i])")
        tr = tr[:, 0]
    if tr.ndim != 4 or tr.shape[-1] != 7 or len(tr) < 1:
        raise BimanwarpError(f"write_recording: trajectory must be (steps + 1, T, bodies, 7), got {np.shape(trajectory)}")
    if not np.all(np.isfinite(tr)):
        raise BimanwarpError("write_recording: the trajectory contains NaN or inf")
    n_frames, T, nb, _ = tr.shape
    labels = [str(x) for x in body_labels]
    if len(labels) != nb:
        raise BimanwarpError(f"write_recording: {len(labels)} body labels for {nb} bodies")
    if directions is None:
        if T > len(TRIAL_DIRECTIONS):
            raise BimanwarpError(f"write_recording: {T} trials, pass their directions")
        directions = TRIAL_DIRECTIONS[:T]
    dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if len(dirs) != T:
        raise BimanwarpError(f"write_recording: {len(dirs)} directions for {T} trials")
    dirs = dirs / np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    names = [trial_name(d) for d in dirs] if trial_names is None else [str(x) for x in trial_names]
    if len(names) != T:
        raise BimanwarpError(f"write_recording: {len(names)} trial names for {T} trials")
    if not (np.isfinite(fps) and fps > 0):
        raise BimanwarpError(f"write_recording: fps must be positive, got {fps!r}")
    hands = hands or HandPair(device=host_device())
    if hands.pose_dim != grasps.pose.shape[1]:
        raise BimanwarpError(f"the hand pair has pose_dim {hands.pose_dim}, the grasps {grasps.pose.shape[1]}")

    def find(label: str) -> int:  # match by the last one or two label components (world prefixes, if any, ignored)
        want = label.split("/")
        hits = [i for i, x in enumerate(labels) if x.split("/")[-len(want):] == want]
        if len(hits) != 1:
            raise BimanwarpError(f"write_recording: body {label!r} is {'missing from' if not hits else 'ambiguous in'} body_labels")
        return hits[0]

    obj_i = find("object")
    link_i = [[find(f"{side}/{body}") for body in h.spec.body_names] for h, side in zip(hands.hands, SIDES)]

    D = diameter_of(grasps.object_vertices)
    s = 2.5 * D if spacing is None else float(spacing)
    if not np.isfinite(s) or s < 0:
        raise BimanwarpError(f"write_recording: spacing must be a non-negative number, got {spacing!r}")

    layer = Sdf.Layer.CreateAnonymous("recording.usda")
    stage = Usd.Stage.Open(layer)
    _init_world(stage)
    steps = n_frames - 1
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(steps)
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    layer.documentation = f"bimanwarp lift-test recording ({RECORDING_FORMAT}): grasp {index} of {grasps.object_name!r}, {T} trials, {steps} control steps"

    proto_obj = f"{PROTOTYPES_PATH}/object"
    _define_mesh(stage, proto_obj, grasps.object_vertices, grasps.object_faces)
    visuals = [_hand_prototypes(stage, h.spec, side) for h, side in zip(hands.hands, SIDES)]
    stage.GetPrimAtPath(PROTOTYPES_PATH).SetSpecifier(Sdf.SpecifierOver)

    Tn = Sdf.ValueTypeNames
    rec = UsdGeom.Xform.Define(stage, RECORDING_PATH).GetPrim()
    start, final = tr[0, :, obj_i], tr[-1, :, obj_i]
    disp_t = np.linalg.norm(tr[:, :, obj_i, :3] - start[None, :, :3], axis=-1)  # (frames, T)
    rot = 2 * np.arccos(np.abs(np.sum(final[:, 3:] * start[:, 3:], axis=1)).clip(0, 1))

    def put(prim, name, typ, value):
        prim.CreateAttribute(f"bimanwarp:{name}", typ, custom=True).Set(value)

    put(rec, "format", Tn.String, RECORDING_FORMAT)
    put(rec, "graspIndex", Tn.Int, index)
    put(rec, "objectName", Tn.String, grasps.object_name)
    put(rec, "pose", Tn.FloatArray, Vt.FloatArray.FromNumpy(np.ascontiguousarray(grasps.pose[index])))
    put(rec, "trialNames", Tn.StringArray, names)
    put(rec, "directions", Tn.Float3Array, Vt.Vec3fArray.FromNumpy(dirs.astype(np.float32)))
    put(rec, "displacement", Tn.DoubleArray, Vt.DoubleArray.FromNumpy(disp_t[-1]))
    put(rec, "rotation", Tn.DoubleArray, Vt.DoubleArray.FromNumpy(rot))
    put(rec, "steps", Tn.Int, steps)
    put(rec, "spacing", Tn.Double, s)

    samples = []  # (attribute path, body index, kind) per trial
    for k in range(T):
        root = f"{RECORDING_PATH}/trial{k}"
        cell = UsdGeom.Xform.Define(stage, root)
        cell.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(k * s, 0.0, 0.0))
        cp = cell.GetPrim()
        put(cp, "trial", Tn.String, names[k])
        put(cp, "loadDirection", Tn.Float3, Gf.Vec3f(*map(float, dirs[k])))
        d_attr = cp.CreateAttribute("bimanwarp:displacement", Tn.Double, custom=True)
        ox = UsdGeom.Xform.Define(stage, f"{root}/object")
        ops = [(ox.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble), ox.AddOrientOp(UsdGeom.XformOp.PrecisionDouble), obj_i)]
        stage.DefinePrim(f"{root}/object/mesh").GetReferences().AddInternalReference(proto_obj)
        for h, side in enumerate(SIDES):
            hops = _posed_hand(stage, f"{root}/{side}", hands.hands[h].spec, visuals[h])
            ops += [(t_op, r_op, link_i[h][j]) for j, (t_op, r_op) in enumerate(hops)]
        _load_arrow(stage, f"{root}/load", dirs[k], (0.0, 0.0, 0.9 * D), 0.5 * D)
        samples.append((d_attr.GetPath(), [(t.GetAttr().GetPath(), r.GetAttr().GetPath(), i) for t, r, i in ops]))

    with Sdf.ChangeBlock():
        for k, (d_path, ops) in enumerate(samples):
            for f in range(n_frames):
                layer.SetTimeSample(d_path, f, float(disp_t[f, k]))
                for t_path, r_path, i in ops:
                    x = tr[f, k, i]
                    layer.SetTimeSample(t_path, f, Gf.Vec3d(*x[:3]))
                    layer.SetTimeSample(r_path, f, Gf.Quatd(x[6], x[3], x[4], x[5]))

    return _export(layer, path)


def read_grasp_arrays(path: str | Path, prefix: str = "valid:") -> dict[str, np.ndarray]:
    """The per-grasp arrays that :func:`write_grasp_arrays` added to a grasp stage, keys without
    ``prefix`` (default: the validation results ``valid:*``, e.g. ``success``, ``reason``); {} if none."""
    path = Path(path)
    stage = _open_stage(path)
    prim = stage.GetPrimAtPath(GRASPS_PATH)
    if not prim:
        raise SceneError(f"{path}: not a bimanwarp grasp stage (no {GRASPS_PATH})")
    out: dict[str, np.ndarray] = {}
    head = f"bimanwarp:{prefix}"
    for a in prim.GetAttributes():
        name = a.GetName()
        if not name.startswith(head) or name.endswith("Shape") or not a.HasAuthoredValue():
            continue
        raw = a.Get()
        v = np.asarray([str(x) for x in raw]) if str(a.GetTypeName()) == "string[]" else np.asarray(raw)
        shape = prim.GetAttribute(name + "Shape")
        if shape and shape.HasAuthoredValue():
            shp = tuple(int(s) for s in shape.Get())
            if int(np.prod(shp)) != v.size:
                raise SceneError(f"{path}:{GRASPS_PATH}: {name} has {v.size} values, not {shp}")
            v = v.reshape(shp)
        out[name[len(head):]] = v
    return out


@dataclass
class Recording:
    """A lift-test recording read back by :func:`read_recording` (poses in the object frame of each
    trial, p (3) + quaternion x y z w (4), as ``HandPair.forward(...).body_tf``)."""

    path: Path
    grasp_index: int
    object_name: str
    pose: np.ndarray  # (62,)
    trial_names: list[str]
    directions: np.ndarray  # (T, 3) load directions, object frame
    displacement: np.ndarray  # (T,) m at the last step
    rotation: np.ndarray  # (T,) rad at the last step
    fps: float  # time codes per second (60 = real time)
    object_vertices: np.ndarray  # (N, 3)
    object_faces: np.ndarray  # (M, 3)
    object_tf: np.ndarray  # (frames, T, 7)
    body_tf: np.ndarray  # (frames, T, 2, NB, 7), hands in SIDES order, links in HandSpec.body_names order

    @property
    def n_frames(self) -> int:
        return self.object_tf.shape[0]


def read_recording(path: str | Path, spec=None) -> Recording:
    """Read a stage written by :func:`write_recording` (SceneError if it is not one or is incomplete)."""
    from pxr import Usd, UsdGeom

    from .assets import load_hand_spec
    from .hand import SIDES

    path = Path(path)
    stage, rec, get = _bimanwarp_prim(path, RECORDING_PATH, RECORDING_FORMAT, "recording")

    names = [str(x) for x in get("trialNames")]
    steps = int(get("steps"))
    T = len(names)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"{PROTOTYPES_PATH}/object"))
    pts = mesh.GetPointsAttr().Get() if mesh else None
    idx = mesh.GetFaceVertexIndicesAttr().Get() if mesh else None
    if pts is None or idx is None or len(idx) % 3:
        raise SceneError(f"{path}: recording has no triangle object mesh {PROTOTYPES_PATH}/object")
    spec = spec or load_hand_spec()
    frames = np.arange(steps + 1, dtype=np.float64)

    def track(prim_path: str) -> np.ndarray:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim:
            raise SceneError(f"{path}: recording lacks {prim_path}")
        t_attr, r_attr = prim.GetAttribute("xformOp:translate"), prim.GetAttribute("xformOp:orient")
        if not t_attr or not r_attr:
            raise SceneError(f"{path}:{prim_path}: no translate/orient ops")
        out = np.empty((len(frames), 7))
        for i, f in enumerate(frames):
            p, q = t_attr.Get(Usd.TimeCode(f)), r_attr.Get(Usd.TimeCode(f))
            if p is None or q is None:
                raise SceneError(f"{path}:{prim_path}: no pose at time code {int(f)}")
            im = q.GetImaginary()
            out[i] = (p[0], p[1], p[2], im[0], im[1], im[2], q.GetReal())
        return out

    obj = np.stack([track(f"{RECORDING_PATH}/trial{k}/object") for k in range(T)], axis=1)
    bodies = np.stack([np.stack([np.stack([track(f"{RECORDING_PATH}/trial{k}/{side}/{b}") for b in spec.body_names], axis=1)
                                 for side in SIDES], axis=1) for k in range(T)], axis=1)
    return Recording(
        path=path, grasp_index=int(get("graspIndex")), object_name=str(get("objectName")),
        pose=np.asarray(get("pose"), dtype=np.float32), trial_names=names,
        directions=np.asarray(get("directions"), dtype=np.float64).reshape(T, 3),
        displacement=np.asarray(get("displacement"), dtype=np.float64), rotation=np.asarray(get("rotation"), dtype=np.float64),
        fps=float(stage.GetTimeCodesPerSecond()), object_vertices=np.asarray(pts, dtype=np.float64),
        object_faces=np.asarray(idx, dtype=np.int32).reshape(-1, 3), object_tf=obj, body_tf=bodies,
    )
