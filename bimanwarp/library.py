"""Objects for datasets: the built-in library, folders of meshes, USD stages, and a preprocessing cache.

**Library.** A seeded generator of large everyday objects for bimanual grasping, built with
manifold3d constructive solid geometry (revolved profiles, extrusions, hulls, booleans), so
every object is a closed, non-self-intersecting manifold by construction. An object's name is
``<family>_<index>`` (e.g. ``basin_017``); its shape parameters are drawn from a generator
seeded by the SHA-256 of the name, so one name always gives the identical mesh, independent of
the order or the set of objects asked for. Families: :data:`FAMILIES`. The z axis is up.

**Sources** (:func:`list_objects`, :func:`load_objects`):

* ``"library"``, ``"library:N"``, ``"library:N:SEED"`` -- :func:`object_names` ``(N, SEED)``;
  ``"library:basin_003,pot_010"`` -- those names;
* a folder -- every mesh file in it (``.obj .stl .ply .glb .gltf .off``, not recursive), named by
  its stem;
* a mesh file -- that one object;
* a USD stage (``.usd .usda .usdc .usdz``) -- its object prims (:func:`bimanwarp.usd.read_scene`),
  named by the prim name.

**Cache.** Repair and scaling (:func:`bimanwarp.objects.make_object`) run once per distinct input:
the result (repaired vertices and faces, scale, offset, density, friction, repairs) is stored
in ``<cache>/objects/<key>.npz``, where ``<key>`` is the SHA-256 of the input mesh's vertices
and faces, the requested diameter/density/friction and the :class:`~bimanwarp.config.ObjectConfig`.
``<cache>`` is ``$BIMANWARP_CACHE`` if set, else ``~/.cache/bimanwarp``. Other preprocessing
(e.g. convex decomposition for simulation) can use :func:`cache_dir` with its own kind.
Cache files are written atomically; an unreadable one is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import tempfile
import zipfile
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .config import DEFAULT, LIBRARY, LibraryConfig, ObjectConfig
from .errors import NPZ_READ_ERRORS, BimanwarpError, ObjectError, SceneError
from .objects import MESH_SUFFIXES, ObjectModel, make_object, read_mesh_file

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
CACHE_ENV = "BIMANWARP_CACHE"
CACHE_FORMAT = "bimanwarp.ObjectCache/1"
_UMASK = os.umask(0o022)
os.umask(_UMASK)


# ----------------------------------------------------------------------------- files, hashes, cache
def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temp file in the same folder, fsync, ``os.replace``.

    A reader sees either the old file or the complete new one; an interrupted write leaves only
    a ``.<name>.tmp-*`` file behind, which no reader opens.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the name's first 64 characters: a long object name must not make the temp name too long for the file system
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:64]}.tmp-{socket.gethostname()}-{os.getpid()}-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - platforms without directory fsync
        pass
    return path


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` (deflate-compressed, no pickle) as bytes; identical arrays give identical bytes
    (fixed zip timestamps), so a file's SHA-256 identifies its content."""
    import io

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for k, v in arrays.items():
            zi = zipfile.ZipInfo(f"{k}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zi.compress_type = zipfile.ZIP_DEFLATED
            zi.external_attr = 0o644 << 16
            with zf.open(zi, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(v), allow_pickle=False)
    return buf.getvalue()


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def hash_arrays(*arrays: np.ndarray, extra: object = None) -> str:
    """SHA-256 hex of arrays (dtype, shape and bytes each) and of ``extra`` as canonical JSON."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    if extra is not None:
        h.update(json.dumps(extra, sort_keys=True, default=str).encode())
    return h.hexdigest()


def object_hash(obj: ObjectModel) -> str:
    """Content hash of an object as grasps see it: repaired vertices (float64) and faces (int32),
    density and friction (SHA-256 hex). The name is not part of it."""
    return hash_arrays(np.asarray(obj.vertices, np.float64), np.asarray(obj.faces, np.int32),
                        extra={"density": float(obj.density), "friction": float(obj.friction)})


def cache_dir(kind: str = "objects") -> Path:
    """``$BIMANWARP_CACHE/<kind>`` if the variable is set, else ``~/.cache/bimanwarp/<kind>``."""
    root = os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "bimanwarp")
    return Path(root) / kind


@lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 of the code that makes cached objects (this module, ``objects.py``, the mesh-check
    kernel that decides whether a repair passes, the trimesh and manifold3d versions): a change to
    any of them makes new cache keys."""
    import manifold3d
    import trimesh

    from . import objects
    from .kernels import mesh_check

    h = hashlib.sha256()
    for mod in (objects.__file__, __file__, mesh_check.__file__):
        h.update(Path(mod).read_bytes())
    h.update(f"trimesh {trimesh.__version__} manifold3d {getattr(manifold3d, '__version__', '?')}".encode())
    return h.hexdigest()


def _options(diameter, density, friction, cfg: ObjectConfig) -> dict:
    return {"format": CACHE_FORMAT, "code": code_hash(), "diameter": diameter, "density": density, "friction": friction, "cfg": asdict(cfg)}


def _cache_key(vertices, faces, diameter, density, friction, cfg: ObjectConfig) -> str:
    return hash_arrays(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), extra=_options(diameter, density, friction, cfg))


def _cache_load(key: str, name: str, source: str) -> ObjectModel | None:
    path = cache_dir("objects") / f"{key}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != CACHE_FORMAT:
                return None
            return ObjectModel(name=name, vertices=z["vertices"].astype(np.float64), faces=z["faces"].astype(np.int32),
                               density=float(z["density"]), friction=float(z["friction"]), scale=float(z["scale"]),
                               offset=z["offset"].astype(np.float64), repairs=list(json.loads(str(z["repairs"]))), source=source)
    except (*NPZ_READ_ERRORS, KeyError, json.JSONDecodeError):
        return None  # unreadable or stale entry: the caller rebuilds and overwrites it


def _cache_save(key: str, obj: ObjectModel) -> None:
    try:
        atomic_write_bytes(cache_dir("objects") / f"{key}.npz", npz_bytes({
            "format": np.str_(CACHE_FORMAT), "vertices": obj.vertices, "faces": obj.faces, "density": np.float64(obj.density),
            "friction": np.float64(obj.friction), "scale": np.float64(obj.scale), "offset": np.asarray(obj.offset, np.float64),
            "repairs": np.str_(json.dumps(obj.repairs))}))
    except OSError:  # a read-only cache folder only costs speed
        pass


def cached_make_object(vertices, faces, name: str, diameter: float | None = None, density: float | None = None,
                       friction: float | None = None, cfg: ObjectConfig = DEFAULT.objects, source: str = "",
                       cache: bool = True) -> ObjectModel:
    """:func:`~bimanwarp.objects.make_object` through the on-disk cache (same result, bit for bit)."""
    if not cache:
        return make_object(vertices, faces, name=name, diameter=diameter, density=density, friction=friction, cfg=cfg, source=source)
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.size == 0 or f.size == 0 or not np.issubdtype(f.dtype, np.integer):  # let make_object word the error
        return make_object(v, f, name=name, diameter=diameter, density=density, friction=friction, cfg=cfg, source=source)
    key = _cache_key(v, f, diameter, density, friction, cfg)
    obj = _cache_load(key, name, source)
    if obj is None:
        obj = make_object(v, f, name=name, diameter=diameter, density=density, friction=friction, cfg=cfg, source=source)
        _cache_save(key, obj)
    return obj


# ----------------------------------------------------------------------------- CSG helpers
def _m3():
    import manifold3d

    return manifold3d


def _cs(points) -> "object":
    """A CrossSection from one closed polygon (any orientation)."""
    m3 = _m3()
    p = np.asarray(points, dtype=np.float64)
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    if area < 0:
        p = p[::-1]
    return m3.CrossSection([p])


def _revolve(profile, segments: int):
    """Revolve an (r, z) profile polygon about the z axis, turned by half a segment so that no
    vertex lies on the x-z or y-z planes, where handles and spouts attach (vertices of two
    surfaces meeting in one spot leave slivers in booleans)."""
    return _m3().Manifold.revolve(_cs(profile), segments).rotate((0.0, 0.0, 180.0 / segments))


def _vessel(radius: Callable[[np.ndarray], np.ndarray], height: float, wall: float, segments: int, n=8, closed: bool = False):
    """A revolved vessel with outer radius ``radius(z)`` for z in [0, height]: open at the top
    (a shell of thickness ``wall`` with a floor) or, with ``closed``, solid. ``n``: profile rows
    (evenly spaced), or the rows as fractions of the height (0 and 1 included)."""
    t = np.linspace(0.0, 1.0, n) if np.isscalar(n) else np.asarray(n, dtype=np.float64)
    z = t * height
    r = radius(z)
    outer = [(0.0, 0.0), *zip(r, z), (0.0, height)]
    body = _revolve(outer, segments)
    if closed:
        return body
    zi = wall + t * (height - wall)
    ri = radius(zi) - wall
    inner = [(0.0, wall), *zip(ri, zi), (ri[-1], height + 1.0), (0.0, height + 1.0)]
    return body - _revolve(inner, segments)


def _tube_arc(major: float, minor: float, degrees: float, cfg: LibraryConfig):
    """A tube of radius ``minor`` along a circular arc of radius ``major`` in the xy plane,
    from angle 0 (on +x) to ``degrees`` (counter-clockwise), flat ends."""
    m3 = _m3()
    circle = m3.CrossSection.circle(minor, cfg.detail_segments).translate((major, 0.0))
    return m3.Manifold.revolve(circle, max(8, int(cfg.segments * 1.5)), degrees)


def _bail(span: float, minor: float, z: float, cfg: LibraryConfig, yaw: float = 0.0, stretch: float = 1.0):
    """A half-circle handle over the top in the xz plane (turned by ``yaw`` degrees about z),
    ends at (+-span, 0, z), its height ``stretch`` times its half-span (bucket bail, kettle handle)."""
    return _tube_arc(span, minor, 180.0, cfg).rotate((90.0, 0.0, yaw)).scale((1.0, 1.0, stretch)).translate((0.0, 0.0, z))


def _loop(x: float, half: float, minor: float, z: float, cfg: LibraryConfig, yaw: float = 0.0, bulge: float = 1.0):
    """A D-shaped side handle in the vertical plane through the x axis: a half circle bulging
    towards +x, its ends at (x, 0, z +- half); ``yaw`` (degrees) turns it about z; ``bulge``
    scales its reach."""
    arc = _tube_arc(half, minor, 180.0, cfg).rotate((0.0, 0.0, -90.0)).rotate((90.0, 0.0, 0.0))
    return arc.scale((bulge, 1.0, 1.0)).translate((x, 0.0, z)).rotate((0.0, 0.0, yaw))


def _rounded_rect(length: float, width: float, r: float, cfg: LibraryConfig, segments: int | None = None):
    m3 = _m3()
    r = min(r, 0.49 * min(length, width))
    return m3.CrossSection.square((length - 2 * r, width - 2 * r), center=True).offset(r, m3.JoinType.Round, 2.0, segments or cfg.segments)


def _rbox(length: float, width: float, height: float, r: float, cfg: LibraryConfig, scale_top=(1.0, 1.0)):
    """A box with rounded vertical edges, bottom at z = 0 (optionally flaring: ``scale_top``)."""
    return _m3().Manifold.extrude(_rounded_rect(length, width, r, cfg), height, 0, 0.0, scale_top)


def _soft_box(length: float, width: float, height: float, r: float, cfg: LibraryConfig):
    """A box with every edge and corner rounded (hull of 8 spheres), bottom at z = 0."""
    m3 = _m3()
    r = min(r, 0.49 * min(length, width, height))
    s = m3.Manifold.sphere(r, cfg.detail_segments)
    corners = [(sx * (length / 2 - r), sy * (width / 2 - r), r + sz * (height - 2 * r)) for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 1)]
    return m3.Manifold.batch_hull([s.translate(c) for c in corners])


def _capsule(a, b, r: float, cfg: LibraryConfig):
    m3 = _m3()
    s = m3.Manifold.sphere(r, cfg.detail_segments)
    return m3.Manifold.batch_hull([s.translate(tuple(map(float, a))), s.translate(tuple(map(float, b)))])


def _slot(center, length: float, height: float, depth: float, axis: str, cfg: LibraryConfig):
    """A stadium-shaped prism (rounded slot) of the given size, its depth along ``axis`` ('x' or 'y')."""
    cs = _rounded_rect(length, height, 0.5 * min(length, height), cfg, cfg.detail_segments)
    prism = _m3().Manifold.extrude(cs, depth).translate((0.0, 0.0, -depth / 2)).rotate((90.0, 0.0, 0.0))  # length on x, height on z, depth on y
    if axis == "x":
        prism = prism.rotate((0.0, 0.0, 90.0))
    return prism.translate(tuple(map(float, center)))


def _union(parts):
    m3 = _m3()
    return m3.Manifold.batch_boolean(list(parts), m3.OpType.Add)


def _cyl(h: float, r0: float, r1: float, segs: int):
    return _m3().Manifold.cylinder(h, r0, r1, segs)


# ----------------------------------------------------------------------------- families
# Each builder takes (rng, cfg) and returns a manifold3d.Manifold in metres (z up); the scale
# is normalized afterwards (make_object(diameter=...)), so sizes only set the proportions.
def _basin(rng, cfg):
    rb = rng.uniform(0.08, 0.13)
    rt = rb * rng.uniform(1.2, 1.6)
    h = rng.uniform(0.07, 0.15)
    wall = rng.uniform(0.006, 0.012)
    p = rng.uniform(0.6, 1.3)
    m = _vessel(lambda z: rb + (rt - rb) * (z / h) ** p, h, wall, cfg.segments, n=8)
    if rng.random() < 0.6:  # rolled rim
        m = m + _tube_arc(rt - 0.5 * wall, rng.uniform(0.7, 1.1) * wall, 360.0, cfg).translate((0, 0, h))
    if rng.random() < 0.35:  # oval basin
        m = m.scale((rng.uniform(1.1, 1.5), 1.0, 1.0))
    return m


def _tub(rng, cfg):
    L, W = rng.uniform(0.3, 0.5), rng.uniform(0.2, 0.32)
    h = rng.uniform(0.12, 0.25)
    r = rng.uniform(0.03, 0.09)
    wall = rng.uniform(0.006, 0.012)
    flare = rng.uniform(1.0, 1.18)
    outer = _rbox(L, W, h, r, cfg, (flare, flare))
    hi = h - wall + 0.05  # the inner cut pokes out of the top; its flare matches the outer wall at z = h
    sx = 1 + ((flare * L - 2 * wall) / (L - 2 * wall) - 1) * hi / (h - wall)
    sy = 1 + ((flare * W - 2 * wall) / (W - 2 * wall) - 1) * hi / (h - wall)
    inner = _rbox(L - 2 * wall, W - 2 * wall, hi, max(r - wall, 0.005), cfg, (sx, sy)).translate((0, 0, wall))
    m = outer - inner
    if rng.random() < 0.5:  # rim lip
        lip = rng.uniform(0.008, 0.02)
        ring = _rbox(flare * L + 2 * lip, flare * W + 2 * lip, 1.5 * wall, r + lip, cfg) - _rbox(flare * L - 2 * wall, flare * W - 2 * wall, 2 * wall, max(r - wall, 0.005), cfg).translate((0, 0, -0.25 * wall))
        m = m + ring.translate((0, 0, h - 1.5 * wall))
    if rng.random() < 0.6:  # hand slots through the short walls
        sl, sh = rng.uniform(0.06, 0.1), rng.uniform(0.02, 0.03)
        zc = h - 1.5 * sh - 2 * wall
        m = m - _slot((0, 0, zc), sl, sh, 2 * flare * L, "x", cfg)
    return m


def _crate(rng, cfg):
    L, W, H = rng.uniform(0.3, 0.5), rng.uniform(0.22, 0.35), rng.uniform(0.15, 0.3)
    wall = rng.uniform(0.008, 0.015)
    r = rng.uniform(0.005, 0.03)
    m = _rbox(L, W, H, r, cfg) - _rbox(L - 2 * wall, W - 2 * wall, H, max(r - wall, 0.003), cfg).translate((0, 0, wall))
    rows = int(rng.integers(1, 4))
    cols = int(rng.integers(3, 7))
    margin = 0.25 * H / rows + 2 * wall
    zs = np.linspace(wall + margin, H - margin - 0.04, rows) if rows > 1 else [0.5 * (H - 0.03)]
    pitch = (L - 4 * wall) / cols
    sl = pitch * rng.uniform(0.4, 0.7)
    sh = min(rng.uniform(0.02, 0.05), 0.5 * H / rows)
    cuts = [_slot((-0.5 * L + 2 * wall + pitch * (i + 0.5), 0, z), sl, sh, 2 * W, "y", cfg) for z in zs for i in range(cols)]
    hl, hh = rng.uniform(0.07, 0.11), rng.uniform(0.025, 0.035)  # hand holes in the short walls
    cuts.append(_slot((0, 0, H - hh - 0.025), min(hl, 0.7 * W), hh, 2 * L, "x", cfg))
    return m - _union(cuts)


def _box(rng, cfg):
    L, W, H = rng.uniform(0.2, 0.45), rng.uniform(0.15, 0.35), rng.uniform(0.1, 0.35)
    r = rng.uniform(0.005, 0.04)
    kind = rng.choice(["plain", "lid", "toolbox", "cooler"])
    m = _soft_box(L, W, H, r, cfg)
    if kind == "lid":  # an overhanging lid
        lip = rng.uniform(0.005, 0.015)
        t = rng.uniform(0.02, 0.05)
        m = m + _soft_box(L + 2 * lip, W + 2 * lip, t, min(r + lip, 0.4 * t), cfg).translate((0, 0, H - t))
    elif kind == "toolbox":  # carry handle across the top
        span = rng.uniform(0.25, 0.4) * L
        m = m + _bail(span, rng.uniform(0.008, 0.014), H - 0.02, cfg)
    elif kind == "cooler":  # bar handles on the short sides
        for s in (-1, 1):
            a = (s * (L / 2 - 0.01), -0.3 * W, H * 0.75)
            b = (s * (L / 2 - 0.01), 0.3 * W, H * 0.75)
            post = rng.uniform(0.008, 0.013)
            bar = _capsule((s * (L / 2 + 0.03), -0.3 * W, H * 0.75), (s * (L / 2 + 0.03), 0.3 * W, H * 0.75), post, cfg)
            m = m + bar + _capsule(a, (a[0] + s * 0.03, a[1], a[2]), post, cfg) + _capsule(b, (b[0] + s * 0.03, b[1], b[2]), post, cfg)
    if rng.random() < 0.4 and kind != "cooler":  # finger recesses in the short sides
        d = min(0.015, 0.3 * (L / 2))
        for s in (-1, 1):
            m = m - _soft_box(d * 2, 0.4 * W, 0.2 * H, 0.4 * d, cfg).translate((s * L / 2, 0, 0.55 * H))
    return m


def _bucket(rng, cfg):
    rb = rng.uniform(0.09, 0.13)
    rt = rb * rng.uniform(1.08, 1.3)
    h = rng.uniform(0.2, 0.32)
    wall = rng.uniform(0.006, 0.01)
    m = _vessel(lambda z: rb + (rt - rb) * z / h, h, wall, cfg.segments, n=2)
    m = m + _tube_arc(rt - 0.5 * wall, 1.2 * wall, 360.0, cfg).translate((0, 0, h))  # rim
    d = rng.uniform(0.02, 0.04)
    z = h - d
    R = rb + (rt - rb) * z / h - 0.5 * wall
    minor = rng.uniform(0.006, 0.01)
    if rng.random() < 0.5:  # bail folded down to one side, about the lugs' axis
        bail = _bail(R, minor, 0.0, cfg).rotate((rng.uniform(55, 80), 0, 0)).translate((0, 0, z))
    else:
        bail = _bail(R, minor, z, cfg)
    lugs = [_m3().Manifold.sphere(1.8 * minor, cfg.detail_segments).translate((s * R, 0, z)) for s in (-1, 1)]
    return m + bail + _union(lugs)


def _pot(rng, cfg):
    r = rng.uniform(0.1, 0.15)
    h = rng.uniform(0.1, 0.22)
    wall = rng.uniform(0.005, 0.01)
    fillet = rng.uniform(0.01, 0.03)

    def radius(z):
        return r - fillet + np.sqrt(np.clip(fillet**2 - np.clip(fillet - z, 0, None) ** 2, 0, None))

    lidded = rng.random() < 0.4
    m = _vessel(radius, h, wall, cfg.segments, n=[*(fillet / h * (1 - np.cos(np.linspace(0, 0.5 * np.pi, 6)))), 1.0], closed=lidded)
    if lidded:  # lid with a knob (solid, so no sealed cavity)
        m = m + _cyl(0.012, r + 0.006, r + 0.004, cfg.segments).translate((0, 0, h - 0.004))
        m = m + _cyl(0.03, 0.012, 0.018, cfg.detail_segments).translate((0, 0, h)) + _m3().Manifold.sphere(0.02, cfg.detail_segments).translate((0, 0, h + 0.035))
    else:
        m = m + _tube_arc(r - 0.5 * wall, 0.9 * wall, 360.0, cfg).translate((0, 0, h))
    minor = rng.uniform(0.007, 0.012)
    if rng.random() < 0.5:  # two D loops
        half = rng.uniform(0.02, 0.035)
        zc = h - half - 0.01
        m = m + _loop(r - 0.5 * wall, half, minor, zc, cfg) + _loop(r - 0.5 * wall, half, minor, zc, cfg, yaw=180.0)
    else:  # two flat ear handles
        for s in (-1, 1):
            ear = _soft_box(rng.uniform(0.05, 0.08), rng.uniform(0.05, 0.08), 0.02, 0.008, cfg)
            m = m + ear.translate((s * (r + 0.015), 0, h - 0.045))
    return m


def _pan(rng, cfg):
    r = rng.uniform(0.1, 0.16)
    h = rng.uniform(0.035, 0.07)
    wall = rng.uniform(0.005, 0.009)
    flare = rng.uniform(1.0, 1.25)
    m = _vessel(lambda z: r + r * (flare - 1) * (z / h) ** 1.5, h, wall, cfg.segments, n=6)
    rt = r * flare
    tilt = np.radians(rng.uniform(5, 25))
    length = rng.uniform(0.16, 0.26)
    start = np.array([rt - 1.5 * wall, 0.0, 0.6 * h])
    end = start + length * np.array([np.cos(tilt), 0.0, np.sin(tilt)])
    thick = rng.uniform(0.01, 0.016)
    if rng.random() < 0.5:
        m = m + _capsule(start, end, thick, cfg)
    else:  # flat handle: hull of four spheres
        s = _m3().Manifold.sphere(0.6 * thick, cfg.detail_segments)
        w = rng.uniform(0.015, 0.025)
        pts = [start + [0, sy * w, 0] for sy in (-1, 1)] + [end + [0, sy * 1.4 * w, 0] for sy in (-1, 1)]
        m = m + _m3().Manifold.batch_hull([s.translate(tuple(map(float, p))) for p in pts])
    if rng.random() < 0.5:  # helper handle opposite
        m = m + _loop(rt - 0.5 * wall - 0.003, 0.018, 0.007, h - 0.025, cfg, yaw=180.0, bulge=1.2)
    return m


def _kettle(rng, cfg):
    rb = rng.uniform(0.08, 0.12)
    h = rng.uniform(0.16, 0.26)
    bulge = rng.uniform(0.0, 0.03)
    taper = rng.uniform(0.55, 0.85)

    def radius(z):
        t = z / h
        return rb * (1 - (1 - taper) * t**2) + bulge * np.sin(np.pi * t)

    m = _vessel(radius, h, 0.0, cfg.segments, n=10, closed=True)
    rtop = float(radius(np.array([h]))[0])
    m = m + _cyl(0.02, 0.7 * rtop, 0.5 * rtop, cfg.segments).translate((0, 0, h - 0.005))
    m = m + _m3().Manifold.sphere(0.015, cfg.detail_segments).translate((0, 0, h + 0.025))
    # spout: a tapered cylinder from inside the body, tilted towards +x
    ang = rng.uniform(35, 60)
    spout = _cyl(rng.uniform(0.12, 0.18), rng.uniform(0.018, 0.028), rng.uniform(0.008, 0.014), cfg.detail_segments)
    m = m + spout.rotate((0.0, ang, 0.0)).translate((0.3 * rb, 0, 0.25 * h))
    minor = rng.uniform(0.008, 0.013)
    if rng.random() < 0.5:  # handle over the top
        m = m + _bail(0.8 * rtop, minor, h - 0.015, cfg, yaw=90.0, stretch=rng.uniform(1.0, 1.5))
    else:  # side handle opposite the spout
        half = 0.3 * h
        x = float(radius(np.array([0.55 * h]))[0]) - 0.01
        m = m + _loop(x, half, minor, 0.55 * h, cfg, yaw=180.0, bulge=rng.uniform(0.8, 1.3))
    return m


def _bottle(rng, cfg):
    rb = rng.uniform(0.06, 0.12)
    hb = rng.uniform(0.15, 0.35)
    hs = rng.uniform(0.03, 0.08)
    rn = rng.uniform(0.015, 0.03)
    hn = rng.uniform(0.02, 0.05)
    f = rng.uniform(0.005, 0.02)
    prof = [(0.0, 0.0), (rb - f, 0.0), (rb, f), (rb, hb)]
    t = np.linspace(0, 1, 8)[1:]
    prof += [(rn + (rb - rn) * np.cos(0.5 * np.pi * s), hb + hs * np.sin(0.5 * np.pi * s)) for s in t]
    top = hb + hs + hn
    rc = rn + rng.uniform(0.002, 0.006)
    prof += [(rn, top - 0.02), (rc, top - 0.02), (rc, top), (0.0, top)]
    segs = int(rng.choice([cfg.segments, cfg.segments, 8, 6, 4]))
    m = _revolve(prof, segs)
    if segs == 4:
        m = m.rotate((0, 0, 45.0))
    if rng.random() < 0.4:  # jug handle
        half = 0.25 * hb
        m = m + _loop(0.85 * rb * (np.cos(np.pi / segs) if segs < 16 else 1.0), half, rng.uniform(0.008, 0.012), hb - half - 0.01, cfg, bulge=1.3)
    return m


def _cylinder(rng, cfg):
    r = rng.uniform(0.04, 0.15)
    h = r * rng.uniform(0.4, 6.0)
    kind = rng.choice(["plain", "rounded", "pipe", "prism"])
    if kind == "rounded":
        f = rng.uniform(0.15, 0.45) * min(r, h / 2)
        a = np.linspace(0, 0.5 * np.pi, 8)
        prof = [(0.0, 0.0), *[(r - f + f * np.sin(x), f - f * np.cos(x)) for x in a], *[(r - f + f * np.cos(x), h - f + f * np.sin(x)) for x in a], (0.0, h)]
        return _revolve(prof, cfg.segments)
    if kind == "pipe":
        wall = rng.uniform(0.1, 0.35) * r
        return _cyl(h, r, r, cfg.segments) - _cyl(h + 0.02, r - wall, r - wall, cfg.segments).translate((0, 0, -0.01))
    if kind == "prism":
        return _cyl(h, r, r, int(rng.choice([3, 5, 6, 8])))
    return _cyl(h, r, r, cfg.segments)


def _ellipsoid(rng, cfg):
    a = rng.uniform(0.08, 0.2)
    b = a * rng.uniform(0.5, 1.0)
    c = a * rng.uniform(0.4, 1.3)
    m = _m3().Manifold.sphere(1.0, cfg.segments).scale((a, b, c))
    kind = rng.random()
    if kind < 0.3:  # egg: wider at the bottom
        k = rng.uniform(0.1, 0.3)
        m = m.warp(lambda p: (p[0] * (1 - k * p[2] / c), p[1] * (1 - k * p[2] / c), p[2]))
    elif kind < 0.5:  # flattened bottom (sits on a table)
        m = m.trim_by_plane((0.0, 0.0, 1.0), -rng.uniform(0.5, 0.8) * c)
    return m


def _ring(rng, cfg):
    R = rng.uniform(0.1, 0.2)
    r = R / rng.uniform(2.5, 7.0)
    kind = rng.choice(["torus", "flat", "wheel", "oval"])
    m3 = _m3()
    if kind == "flat":  # rounded-rectangle section (lifebuoy, flat ring)
        sec = _rounded_rect(2 * r, 2 * r * rng.uniform(0.4, 1.6), 0.4 * r, cfg, cfg.detail_segments).translate((R, 0.0))
        return m3.Manifold.revolve(sec, int(1.5 * cfg.segments))
    ring = m3.Manifold.revolve(m3.CrossSection.circle(r, cfg.detail_segments + 4).translate((R, 0.0)), int(1.5 * cfg.segments))
    if kind == "wheel":  # steering wheel: hub and spokes
        n = int(rng.integers(2, 5))
        hub = _cyl(1.6 * r, 2 * r, 2 * r, cfg.detail_segments * 2).translate((0, 0, -0.8 * r))
        spokes = [_capsule((0, 0, 0), (R * np.cos(t), R * np.sin(t), 0.0), 0.6 * r, cfg) for t in np.pi / 2 + 2 * np.pi * np.arange(n) / n]
        return _union([ring, hub, *spokes])
    if kind == "oval":
        return ring.scale((rng.uniform(1.15, 1.6), 1.0, 1.0))
    return ring


def _appliance(rng, cfg):
    L, W, H = rng.uniform(0.25, 0.5), rng.uniform(0.2, 0.4), rng.uniform(0.2, 0.5)
    r = rng.uniform(0.005, 0.025)
    m = _soft_box(L, W, H, r, cfg)
    parts = [m]
    front = -W / 2
    n_knobs = int(rng.integers(1, 6))
    kr = rng.uniform(0.01, 0.02)
    kx = L / 2 - 0.04 - kr
    for i in range(n_knobs):  # knobs on the front (-y), a column at the right
        z = H * (0.75 - 0.5 * i / max(n_knobs - 1, 1)) if n_knobs > 1 else 0.6 * H
        knob = _cyl(rng.uniform(0.015, 0.025) + 0.005, kr, 0.85 * kr, cfg.detail_segments).rotate((90.0, 0, 0)).translate((kx, front + 0.005, z))
        parts.append(knob)
    if rng.random() < 0.7:  # door handle bar with two standoffs
        x = rng.uniform(-0.1, 0.1) * L - 0.1 * L
        z0, z1 = 0.3 * H, 0.7 * H
        st = rng.uniform(0.006, 0.01)
        off = rng.uniform(0.025, 0.04)
        parts += [_capsule((x, front - off, z0), (x, front - off, z1), st, cfg),
                  _capsule((x, front + 0.005, z0), (x, front - off, z0), st, cfg),
                  _capsule((x, front + 0.005, z1), (x, front - off, z1), st, cfg)]
    if rng.random() < 0.6:  # feet
        fr = rng.uniform(0.01, 0.02)
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(_cyl(0.02 + r, fr, fr, cfg.detail_segments).translate((sx * (L / 2 - 0.03), sy * (W / 2 - 0.03), -0.015)))
    m = _union(parts)
    if rng.random() < 0.5:  # a recessed display / window panel
        d = 0.006
        m = m - _soft_box(0.45 * L, 2 * d, 0.35 * H, 0.5 * d, cfg).translate((-0.1 * L, front, 0.45 * H))
    if rng.random() < 0.4:  # toaster-like slots on top (pockets)
        for s in (-1, 1):
            m = m - _slot((0, s * 0.15 * W, H), 0.5 * L, 0.06, 0.018, "y", cfg)
    return m


def _barrel(rng, cfg):
    rb = rng.uniform(0.1, 0.17)
    h = rng.uniform(0.25, 0.5)
    bulge = rb * rng.uniform(0.05, 0.2)

    def radius(z):
        return rb + bulge * np.sin(np.pi * z / h)

    m = _vessel(radius, h, 0.0, cfg.segments, n=12, closed=True)
    hoops = int(rng.integers(1, 4))
    hr = rng.uniform(0.006, 0.012)
    for z in np.linspace(0.12, 0.88, hoops) * h if hoops > 1 else [0.5 * h]:
        m = m + _tube_arc(float(radius(np.array([z]))[0]) - 0.3 * hr, hr, 360.0, cfg).translate((0, 0, float(z)))
    if rng.random() < 0.5:  # top rim (drum)
        m = m + _tube_arc(rb - 0.3 * hr, 1.3 * hr, 360.0, cfg).translate((0, 0, h))
    return m


def _tray(rng, cfg):
    L, W = rng.uniform(0.35, 0.55), rng.uniform(0.25, 0.4)
    H = rng.uniform(0.025, 0.06)
    r = rng.uniform(0.01, 0.06)
    wall = rng.uniform(0.006, 0.012)
    floor = rng.uniform(0.005, 0.01)
    m = _rbox(L, W, H, r, cfg) - _rbox(L - 2 * wall, W - 2 * wall, H, max(r - wall, 0.003), cfg).translate((0, 0, floor))
    if rng.random() < 0.6:  # tabs with hand holes at the short ends
        tab = rng.uniform(0.05, 0.08)
        parts, holes = [m], []
        for s in (-1, 1):
            parts.append(_rbox(tab + 2 * wall, 0.5 * W, 0.6 * H, 0.02, cfg).translate((s * (L / 2 + tab / 2 - wall), 0, 0.4 * H)))
            hole = _rounded_rect(0.5 * tab, 0.3 * W, 0.25 * tab, cfg, cfg.detail_segments)
            holes.append(_m3().Manifold.extrude(hole, 4 * H).translate((s * (L / 2 + tab / 2), 0, -H)))
        m = _union(parts) - _union(holes)
    else:  # cut-out handles through the short rims
        m = m - _slot((0, 0, 0.5 * (floor + H) + 0.003), 0.3 * W, 0.5 * (H - floor), 2 * L, "x", cfg)
    return m


#: family name -> builder ``(rng, cfg) -> manifold3d.Manifold``; the order fixes :func:`object_names`.
FAMILIES: dict[str, Callable] = {
    "basin": _basin, "tub": _tub, "crate": _crate, "box": _box, "bucket": _bucket, "pot": _pot, "pan": _pan,
    "kettle": _kettle, "bottle": _bottle, "cylinder": _cylinder, "ellipsoid": _ellipsoid, "ring": _ring,
    "appliance": _appliance, "barrel": _barrel, "tray": _tray,
}
_LIB_NAME = re.compile(r"^([a-z]+)_(\d{3,})$")


# ----------------------------------------------------------------------------- library API
def parse_name(name: str) -> tuple[str, int]:
    """``"basin_017"`` -> ``("basin", 17)``; BimanwarpError for a name that is not a library name."""
    m = _LIB_NAME.match(str(name))
    if not m or m.group(1) not in FAMILIES:
        raise BimanwarpError(f"{name!r} is not a library object name (<family>_<index>, families: {', '.join(FAMILIES)})")
    return m.group(1), int(m.group(2))


def object_names(n: int = LIBRARY.n_objects, seed: int = 0, cfg: LibraryConfig = LIBRARY) -> list[str]:
    """``n`` distinct library names, families taken in turn (``basin_000, tub_000, ..., basin_001, ...``).

    Seed ``s`` uses the indices ``s * cfg.index_block + i`` (so ``basin_017`` for seed 0, ``basin_3017``
    for seed 3): names, and so objects, of different seeds never coincide, and the first ``n`` names
    of a seed are a prefix of its first ``n + 1``.
    """
    if n < 0 or seed < 0:
        raise BimanwarpError(f"object_names needs n >= 0 and seed >= 0, got n={n}, seed={seed}")
    fams = list(FAMILIES)
    if n > len(fams) * cfg.index_block:
        raise BimanwarpError(f"at most {len(fams) * cfg.index_block} library objects per seed, asked for {n}")
    return [f"{fams[k % len(fams)]}_{seed * cfg.index_block + k // len(fams):03d}" for k in range(n)]


def _rng_for(name: str) -> np.random.Generator:
    return np.random.default_rng(int.from_bytes(hashlib.sha256(f"bimanwarp.library:{name}".encode()).digest()[:8], "little"))


_DRAWS: dict[str, int] = {}  # name -> the draw that was used (diagnostics)


def _clean(v: np.ndarray, f: np.ndarray) -> bool:
    """True when make_object will take the mesh as it is: trimesh's processing (vertex merge,
    degenerate-face removal) keeps every face, it is one closed, consistently wound piece, and
    the crossing-triangle check (with its tolerance) finds nothing."""
    import trimesh

    from .device import host_device
    from .objects import count_self_intersections

    t = trimesh.Trimesh(v, f, process=True, validate=True)
    if not (len(t.faces) == len(f) and t.is_watertight and t.is_winding_consistent and t.body_count == 1):
        return False
    return count_self_intersections(t.vertices, t.faces, device=host_device())[0] == 0


def library_mesh(name: str, cfg: LibraryConfig = LIBRARY) -> tuple[np.ndarray, np.ndarray]:
    """The raw CSG mesh of a library object (float64 vertices, int64 faces), in its natural size.

    The shape parameters come from a generator seeded by the name. Booleans can leave sliver
    triangles where two surfaces cross next to a vertex; a draw whose mesh is not clean (see
    :func:`_clean`) is replaced by the next draw of the same name (``name#1``, ``name#2``, ...),
    so every name still gives one fixed, repair-free mesh.
    """
    family, _ = parse_name(name)
    m3 = _m3()
    for attempt in range(cfg.max_draws):
        man = FAMILIES[family](_rng_for(name if attempt == 0 else f"{name}#{attempt}"), cfg)
        # collapse the sliver edges booleans leave where surfaces cross near a vertex (as_original:
        # simplify may then also merge across the boundaries between the input solids)
        man = man.as_original().simplify(cfg.simplify_tolerance)
        if man.status() != m3.Error.NoError or man.is_empty():  # pragma: no cover - a builder bug
            continue
        mesh = man.to_mesh64()
        v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
        f = np.asarray(mesh.tri_verts, dtype=np.int64)
        if _clean(v, f):
            _DRAWS[name] = attempt
            return v, f
    raise ObjectError(f"library object {name}: no clean mesh in {cfg.max_draws} draws")  # pragma: no cover


def make_library_object(name: str, diameter: float | None = None, density: float | None = None, friction: float | None = None,
                        cfg: LibraryConfig = LIBRARY, object_cfg: ObjectConfig = DEFAULT.objects, cache: bool = True) -> ObjectModel:
    """A library object as an :class:`ObjectModel` scaled to ``diameter`` (default ``cfg.diameter``) metres."""
    diameter = cfg.diameter if diameter is None else float(diameter)
    parse_name(name)
    source = f"library:{name}"
    # keyed by the generator (name, LibraryConfig, code hash) rather than the mesh, so a hit skips the CSG too
    key = hashlib.sha256(json.dumps({"library": name, "lib": asdict(cfg), **_options(diameter, density, friction, object_cfg)},
                                    sort_keys=True, default=str).encode()).hexdigest()
    obj = _cache_load(key, name, source) if cache else None
    if obj is None:
        v, f = library_mesh(name, cfg)
        obj = make_object(v, f, name=name, diameter=diameter, density=density, friction=friction, cfg=object_cfg, source=source)
        if cache:
            _cache_save(key, obj)
    return obj


def family_counts(names: Iterable[str]) -> dict[str, int]:
    """Objects per family among library ``names`` (every family listed, in :data:`FAMILIES` order)."""
    out = {k: 0 for k in FAMILIES}
    for n in names:
        out[parse_name(n)[0]] += 1
    return out


# ----------------------------------------------------------------------------- sources
@dataclass(frozen=True)
class ObjectEntry:
    """One object of a source, not loaded yet (picklable: a worker can load it elsewhere).

    ``kind`` is ``"library"`` (``ref`` = the name), ``"file"`` (``ref`` = the mesh path) or ``"usd"``
    (``ref`` = ``"<stage path>:<prim path>"``).
    """

    name: str
    kind: str
    ref: str
    diameter: float | None = None
    density: float | None = None
    friction: float | None = None

    @property
    def source(self) -> str:
        return f"library:{self.ref}" if self.kind == "library" else self.ref

    def load(self, cache: bool = True, cfg: ObjectConfig = DEFAULT.objects) -> ObjectModel:
        if self.kind == "library":
            return make_library_object(self.ref, self.diameter, self.density, self.friction, object_cfg=cfg, cache=cache)
        if self.kind == "file":
            v, f = read_mesh_file(self.ref)
            return cached_make_object(v, f, self.name, self.diameter, self.density, self.friction, cfg, self.ref, cache)
        if self.kind == "usd":
            stage, prim = self.ref.rsplit(":", 1)
            from .usd import scene_object

            so = next((s for s in _read_scene_cached(stage) if s.prim_path == prim), None)
            if so is None:
                raise SceneError(f"{stage}: no object prim {prim}")

            def make(v, f, name, diameter, density, friction, cfg, source):
                return cached_make_object(v, f, name, diameter, density, friction, cfg, source, cache)

            return scene_object(so, self.name, self.diameter, self.density, self.friction, cfg, self.ref, make=make)
        raise BimanwarpError(f"unknown object entry kind {self.kind!r}")


_SCENES: dict[tuple[str, float, int], list] = {}


def _read_scene_cached(path: str):
    from .usd import read_scene

    st = os.stat(path)
    key = (os.path.abspath(path), st.st_mtime, st.st_size)
    if key not in _SCENES:
        _SCENES.clear()
        _SCENES[key] = read_scene(path, collect_errors=True)  # a bad prim fails its own object, not the source
    return _SCENES[key]


def safe_name(name: str) -> str:
    """A file-name-safe object name: characters other than letters, digits, ``_ . -`` become ``_``."""
    s = re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)).lstrip(".-_") or "object"
    return s


def _unique(names: list[str], alts: list[str], where: str, originals: list[str] | None = None) -> list[str]:
    """``names``, with ``alts[i]`` where a name is shared; where those still collide (file-safe
    names of different originals, e.g. two non-ASCII file names), ``alt-<8 hex of the original>``."""
    out = list(names)
    seen: dict[str, int] = {}
    for n in names:
        seen[n] = seen.get(n, 0) + 1
    for i, n in enumerate(names):
        if seen[n] > 1:
            out[i] = alts[i]
    if originals is not None:
        clash = {n for n in out if out.count(n) > 1}
        out = [f"{n}-{hashlib.sha1(o.encode()).hexdigest()[:8]}" if n in clash else n for n, o in zip(out, originals)]
    if len(set(out)) != len(out):
        dup = sorted({n for n in out if out.count(n) > 1})
        raise BimanwarpError(f"{where}: several objects are named {', '.join(dup)}; rename them")
    return out


def list_objects(source, diameter: float | None = None, density: float | None = None, friction: float | None = None,
                 cfg: LibraryConfig = LIBRARY) -> list[ObjectEntry]:
    """The objects of ``source`` (see the module doc) as unloaded :class:`ObjectEntry` s, in a fixed order.

    ``diameter`` rescales every object (library objects default to ``cfg.diameter``; meshes and
    stages keep their own size, or the stage's ``bimanwarp:diameter``); ``density``/``friction``
    override the defaults and the stage's attributes.
    """
    kw = dict(density=density, friction=friction)
    src = str(source)
    path = Path(src).expanduser()
    if src.startswith("library") and not path.exists():
        rest = src[len("library"):]
        if rest and not rest.startswith(":"):
            raise BimanwarpError(f"object source {src!r}: expected library, library:N, library:N:SEED or library:NAME,NAME,...")
        parts = [p for p in rest[1:].split(":")] if rest else []
        if parts and parts[0] and not parts[0].lstrip("-").isdigit():
            if len(parts) != 1:
                raise BimanwarpError(f"object source {src!r}: give names as library:NAME,NAME,...")
            names = [n.strip() for n in parts[0].split(",") if n.strip()]
            for n in names:
                parse_name(n)
            if len(set(names)) != len(names):
                raise BimanwarpError(f"object source {src!r}: a name is repeated")
        else:
            try:
                n = int(parts[0]) if parts and parts[0] else cfg.n_objects
                seed = int(parts[1]) if len(parts) > 1 else 0
            except ValueError:
                raise BimanwarpError(f"object source {src!r}: N and SEED must be integers") from None
            if len(parts) > 2:
                raise BimanwarpError(f"object source {src!r}: expected library:N:SEED")
            if n < 1:
                raise BimanwarpError(f"object source {src!r}: no objects (library:N needs N >= 1)")
            names = object_names(n, seed, cfg)
        d = cfg.diameter if diameter is None else float(diameter)
        return [ObjectEntry(n, "library", n, d, **kw) for n in names]
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise BimanwarpError(f"{path}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
        names = _unique([safe_name(p.stem) for p in files], [safe_name(p.name.replace(".", "_")) for p in files], str(path), [p.name for p in files])
        return [ObjectEntry(n, "file", str(p), diameter, **kw) for n, p in zip(names, files)]
    if path.is_file() and path.suffix.lower() in USD_SUFFIXES:
        from .usd import scene_object_names

        scene = _read_scene_cached(str(path))
        names = scene_object_names(scene, path)
        return [ObjectEntry(n, "usd", f"{path}:{s.prim_path}", diameter, **kw) for n, s in zip(names, scene)]
    if path.is_file() and path.suffix.lower() in MESH_SUFFIXES:
        return [ObjectEntry(safe_name(path.stem), "file", str(path), diameter, **kw)]
    if not path.exists():
        raise BimanwarpError(f"object source {src!r}: no such file or folder (or library, library:N)")
    raise BimanwarpError(f"{path}: not a folder of meshes, a mesh file ({', '.join(MESH_SUFFIXES)}) or a USD stage ({', '.join(USD_SUFFIXES)})")


def load_objects(source, diameter: float | None = None, density: float | None = None, friction: float | None = None,
                 cache: bool = True, cfg: LibraryConfig = LIBRARY, object_cfg: ObjectConfig = DEFAULT.objects) -> list[ObjectModel]:
    """Every object of ``source`` (``"library[:N[:SEED]]"``, a folder of meshes, a mesh file or a USD
    stage), repaired and scaled through the cache, in :func:`list_objects` order."""
    return [e.load(cache=cache, cfg=object_cfg) for e in list_objects(source, diameter, density, friction, cfg)]


__all__ = [
    "CACHE_ENV", "FAMILIES", "ObjectEntry", "atomic_write_bytes", "cache_dir", "cached_make_object", "family_counts",
    "hash_arrays", "library_mesh", "list_objects", "load_objects", "make_library_object", "npz_bytes", "object_hash", "object_names",
    "parse_name", "safe_name", "sha256_file",
]
