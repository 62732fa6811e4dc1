"""Objects: load a mesh, make it a true manifold, scale it, mass properties, SDF on Warp.

Every problem with the input is an :class:`~bimanwarp.errors.ObjectError` with one clear
message, raised before any kernel sees the data.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
import warp as wp

from .config import DEFAULT, ObjectConfig
from .device import resolve_device
from .errors import ObjectError, relabelled
from .kernels import mesh_check as kcheck
from .kernels import sdf as ksdf

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
#: Y-up points (glTF, Y-up USD stages) into the Z-up object frame: +90 degrees about x (row vectors: p @ Y_UP_TO_Z_UP)
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


# ----------------------------------------------------------------------------- helpers
def diameter_of(vertices: np.ndarray) -> float:
    """The object's diameter (see :data:`bimanwarp.config.DIAMETER_DEFINITION`)."""
    v = np.asarray(vertices, dtype=np.float64)
    if len(v) > 64:
        try:
            v = trimesh.convex.convex_hull(v).vertices
        except Exception:  # flat input: the hull fails, the brute force below still works
            pass
    best = 0.0
    for i in range(0, len(v), 1024):
        d = np.linalg.norm(v[i : i + 1024, None, :] - v[None, :, :], axis=-1)
        best = max(best, float(d.max()))
    return best


def count_self_intersections(vertices: np.ndarray, faces: np.ndarray, device: str | None = None,
                             tolerance: float = DEFAULT.objects.self_intersection_tolerance) -> tuple[int, tuple[int, int]]:
    """Number of crossing triangle pairs (sharing no vertex), and one example pair
    (``ObjectConfig.self_intersection_tolerance``)."""
    device = resolve_device(device)
    pts = wp.array(np.asarray(vertices, dtype=np.float32), dtype=wp.vec3, device=device)
    idx = wp.array(np.asarray(faces, dtype=np.int32), dtype=int, device=device)
    mesh = wp.Mesh(points=pts, indices=idx.flatten())
    count = wp.zeros(1, dtype=int, device=device)
    example = wp.full(2, -1, dtype=int, device=device)
    wp.launch(kcheck.count_self_intersections, dim=len(faces), inputs=[mesh.id, pts, idx, float(tolerance)], outputs=[count, example], device=device)
    ex = example.numpy()
    return int(count.numpy()[0]), (int(ex[0]), int(ex[1]))


def _manifold_union(parts: list[trimesh.Trimesh], name: str) -> trimesh.Trimesh:
    import manifold3d

    mans = []
    for i, p in enumerate(parts):
        m = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=np.asarray(p.vertices, np.float64), tri_verts=np.asarray(p.faces, np.uint32)))
        if m.status() != manifold3d.Error.NoError:
            raise ObjectError(f"{name}: piece {i} of the mesh is not a closed manifold ({m.status().name}); cannot repair")
        mans.append(m)
    u = manifold3d.Manifold.batch_boolean(mans, manifold3d.OpType.Add)
    out = u.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)


def make_manifold(vertices, faces, name: str = "object", cfg: ObjectConfig = DEFAULT.objects) -> tuple[trimesh.Trimesh, list[str]]:
    """Return a closed, consistently oriented, non-self-intersecting mesh and the repairs done.

    Overlapping closed pieces (e.g. convex-decomposition output, which trimesh still calls
    watertight) are merged by a manifold3d union. An open surface, a single self-crossing
    piece or a flat mesh cannot be repaired and raises :class:`ObjectError`.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.size == 0 or f.size == 0:
        raise ObjectError(f"{name}: the mesh is empty (no vertices or no faces)")
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ObjectError(f"{name}: expected (N, 3) vertices and (M, 3) triangles, got {v.shape} and {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ObjectError(f"{name}: face indices must be integers, got {f.dtype}")
    v = v.astype(np.float64)
    if not np.all(np.isfinite(v)):
        n_bad = int((~np.isfinite(v)).any(1).sum())
        raise ObjectError(f"{name}: the mesh has {n_bad} {'vertex' if n_bad == 1 else 'vertices'} with NaN or inf coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise ObjectError(f"{name}: face indices out of range [0, {len(v)})")

    repairs: list[str] = []
    mesh = trimesh.Trimesh(v, f, process=True, validate=True, merge_tex=True, merge_norm=True)
    # trimesh's validation turns inward or inconsistent faces outward without saying so: name it as a repair
    raw = trimesh.Trimesh(v, f, process=True, validate=False, merge_tex=True, merge_norm=True)
    if raw.is_watertight and (not raw.is_winding_consistent or float(raw.volume) < 0):
        repairs.append("reoriented faces (normals made outward and consistent)")
    if cfg.merge_tolerance > trimesh.tol.merge:  # trimesh's processing merged to its own tolerance already
        n_before = len(mesh.vertices)
        mesh.merge_vertices(merge_tex=True, merge_norm=True, digits_vertex=trimesh.util.decimal_to_digits(cfg.merge_tolerance))
        mesh.process(validate=True)
        if len(mesh.vertices) < n_before:
            repairs.append(f"merged {n_before - len(mesh.vertices)} vertices within {cfg.merge_tolerance:g}")
    if len(mesh.faces) == 0:
        raise ObjectError(f"{name}: every face is degenerate (zero area); the mesh has no volume")
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
        if not mesh.is_watertight:
            _, uses = np.unique(mesh.edges_sorted, axis=0, return_counts=True)  # a closed 2-manifold uses every edge twice
            n_open, n_shared = int((uses == 1).sum()), int((uses > 2).sum())
            raise ObjectError(f"{name}: the mesh is not a closed surface ({n_open} open edge{'s' * (n_open != 1)}, "
                              f"{n_shared} edge{'s' * (n_shared != 1)} shared by more than two faces) and could not be repaired")
        repairs.append("filled holes")
    parts = mesh.split(only_watertight=False)
    for p in parts:
        trimesh.repair.fix_normals(p)
    if len(parts) > 1:
        mesh = trimesh.util.concatenate(parts)
    else:
        trimesh.repair.fix_normals(mesh)
    if float(mesh.volume) <= 0:
        raise ObjectError(f"{name}: the mesh encloses no volume")

    n_cross, example = count_self_intersections(mesh.vertices, mesh.faces, tolerance=cfg.self_intersection_tolerance)
    if len(parts) > 1:
        # Union of the pieces: merges overlapping pieces, drops nested ones, keeps disjoint ones.
        mesh = _manifold_union(parts, name)
        repairs.append(f"manifold3d union of {len(parts)} pieces" + (f" ({n_cross} crossing triangle pairs)" if n_cross else ""))
        n_cross, example = count_self_intersections(mesh.vertices, mesh.faces, tolerance=cfg.self_intersection_tolerance)
    if n_cross:
        raise ObjectError(f"{name}: the surface intersects itself ({n_cross} crossing triangle pairs, e.g. faces {example}) and is one piece; cannot repair")
    if not mesh.is_watertight or not mesh.is_winding_consistent:
        raise ObjectError(f"{name}: repair did not give a closed, consistently oriented surface")
    diam = diameter_of(mesh.vertices)
    if diam <= 0 or float(mesh.volume) < cfg.min_relative_volume * diam**3:
        raise ObjectError(f"{name}: the mesh has (almost) zero volume ({float(mesh.volume):.3g} for diameter {diam:.3g}): it is flat")
    return mesh, repairs


def read_mesh_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of any mesh trimesh reads (OBJ, STL, PLY, GLB, ...). glTF/GLB is Y-up
    by its specification: its points are turned +90 degrees about x into bimanwarp's Z-up frame
    (as a Y-up USD stage's are)."""
    path = Path(path)
    if path.is_dir():
        raise ObjectError(f"{path}: is a folder; give one mesh file (a folder of meshes: bimanwarp dataset --objects {path})")
    if not path.is_file():
        raise ObjectError(f"{path}: no such file")
    if path.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz"):
        raise ObjectError(f"{path}: is a USD stage, not a mesh file; read its objects with --usd {path}")
    if path.suffix.lower() == ".npz":
        raise ObjectError(f"{path}: is not a mesh file (.npz: a grasp file? its object is read by validate / render / view)")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for files that are not meshes
        raise ObjectError(f"{path}: cannot read it as a mesh ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ObjectError(f"{path}: the file holds no triangle mesh")
    v = np.asarray(loaded.vertices)
    if path.suffix.lower() in (".glb", ".gltf"):
        v = v @ Y_UP_TO_Z_UP
    return v, np.asarray(loaded.faces)


# ----------------------------------------------------------------------------- model
@dataclass
class ObjectModel:
    """A rigid object in its own frame (metres, centre of mass at the origin)."""

    name: str
    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int32
    density: float
    friction: float
    scale: float  # factor applied to the input coordinates (after unit conversion)
    offset: np.ndarray  # input point p maps to scale * p - offset
    repairs: list[str]
    source: str = ""
    _meshes: dict = field(default_factory=dict, repr=False)

    def __getstate__(self) -> dict:
        """Pickled (to another process) without the per-device Warp meshes, which that process builds anew."""
        return {**self.__dict__, "_meshes": {}}

    @property
    def trimesh(self) -> trimesh.Trimesh:
        m = trimesh.Trimesh(self.vertices, self.faces, process=False)
        m.density = self.density
        return m

    @property
    def diameter(self) -> float:
        return diameter_of(self.vertices)

    @property
    def volume(self) -> float:
        return float(self.trimesh.volume)

    @property
    def mass(self) -> float:
        return self.volume * self.density

    @property
    def inertia(self) -> np.ndarray:
        """3x3 inertia tensor about the centre of mass (kg m^2)."""
        return np.asarray(self.trimesh.moment_inertia)

    def _device_sdf(self, device: str | None) -> tuple[wp.Mesh, ksdf.SdfGrid]:
        device = resolve_device(device)
        if device not in self._meshes:
            pts = wp.array(self.vertices.astype(np.float32), dtype=wp.vec3, device=device)
            idx = wp.array(self.faces.astype(np.int32).ravel(), dtype=int, device=device)
            mesh = wp.Mesh(points=pts, indices=idx, support_winding_number=True)
            # coarse grid of exact SDF values: bounds the SDF everywhere (see kernels/sdf.py)
            lo, hi = self.vertices.min(0), self.vertices.max(0)
            cell = float((hi - lo).max()) / DEFAULT.objects.sdf_grid_cells
            pad = int(np.ceil(max(2.0, DEFAULT.objects.sdf_grid_margin / cell)))
            origin = lo - pad * cell
            dims = tuple(int(x) for x in np.ceil((hi - lo) / cell).astype(int) + 2 * pad + 1)
            grid = ksdf.SdfGrid()
            grid.values = wp.zeros(dims, dtype=float, device=device)
            grid.origin = wp.vec3(*origin)
            grid.cell = cell
            grid.lo = wp.vec3(*(origin - 0.5 * cell))
            grid.hi = wp.vec3(*(origin + cell * (np.asarray(dims) - 0.5)))
            wp.launch(ksdf.grid_values, dim=dims, inputs=[mesh.id, grid.origin, cell, DEFAULT.objects.sdf_max_dist], outputs=[grid.values], device=device)
            self._meshes[device] = (mesh, grid)
        return self._meshes[device]

    def wp_mesh(self, device: str | None = None) -> wp.Mesh:
        """The object's ``wp.Mesh`` on ``device`` (built once per device)."""
        return self._device_sdf(device)[0]

    def sdf_grid(self, device: str | None = None) -> ksdf.SdfGrid:
        """The grid of exact SDF node values that bounds the SDF (see ``kernels/sdf.py``)."""
        return self._device_sdf(device)[1]

    def signed_distance(self, points, device: str | None = None, max_dist: float = DEFAULT.objects.sdf_max_dist):
        """Signed distance (negative inside), outward normal and closest point for (N, 3) points."""
        device = resolve_device(device)
        p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if not np.all(np.isfinite(p)):
            raise ObjectError("query points contain NaN or inf")
        n = len(p)
        pts = wp.array(p, dtype=wp.vec3, device=device)
        dist = wp.zeros(n, dtype=float, device=device)
        nrm = wp.zeros(n, dtype=wp.vec3, device=device)
        cls = wp.zeros(n, dtype=wp.vec3, device=device)
        mesh, grid = self._device_sdf(device)
        wp.launch(ksdf.query_sdf, dim=n, inputs=[mesh.id, grid, pts, max_dist], outputs=[dist, nrm, cls], device=device)
        return dist.numpy(), nrm.numpy(), cls.numpy()

    def signed_distance_wp(self, points: wp.array, max_dist: float = DEFAULT.objects.sdf_max_dist) -> tuple[wp.array, wp.array, wp.array]:
        """Same as :meth:`signed_distance` for a ``wp.array`` of vec3 on its device (no host copy)."""
        device = str(points.device)
        mesh, grid = self._device_sdf(device)
        n = points.shape[0]
        out = (wp.zeros(n, dtype=float, device=device), wp.zeros(n, dtype=wp.vec3, device=device), wp.zeros(n, dtype=wp.vec3, device=device))
        wp.launch(ksdf.query_sdf, dim=n, inputs=[mesh.id, grid, points, max_dist], outputs=list(out), device=device)
        return out

    def surface_points(self, n: int = DEFAULT.objects.n_surface_points, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """n points sampled uniformly (by area) on the surface, with outward face normals."""
        m = self.trimesh
        pts, face = trimesh.sample.sample_surface(m, n, seed=seed)
        return np.asarray(pts), np.asarray(m.face_normals[face])


def make_object(
    vertices,
    faces,
    name: str = "object",
    diameter: float | None = None,
    density: float | None = None,
    friction: float | None = None,
    cfg: ObjectConfig = DEFAULT.objects,
    source: str = "",
) -> ObjectModel:
    """Repair, scale (to ``diameter`` metres if given) and centre a mesh given in metres."""
    density = cfg.density if density is None else float(density)
    friction = cfg.friction if friction is None else float(friction)
    if not np.isfinite(density) or density <= 0:
        raise ObjectError(f"{name}: density must be positive, got {density}")
    if not np.isfinite(friction) or friction < 0:
        raise ObjectError(f"{name}: friction must be non-negative, got {friction}")
    mesh, repairs = make_manifold(vertices, faces, name, cfg)
    d = diameter_of(mesh.vertices)
    if diameter is not None:
        if not np.isfinite(diameter) or diameter <= 0:
            raise ObjectError(f"{name}: requested diameter must be positive, got {diameter}")
        scale = float(diameter) / d
    else:
        lo, hi = cfg.plausible_diameter
        if not lo <= d <= hi:
            raise ObjectError(
                f"{name}: diameter {d:.4g} m is outside [{lo}, {hi}] m -- wrong units? "
                "(give a diameter to rescale, or fix the units, e.g. USD metersPerUnit)"
            )
        scale = 1.0
    v = mesh.vertices * scale
    com = trimesh.Trimesh(v, mesh.faces, process=False).center_mass
    return ObjectModel(
        name=name,
        vertices=v - com,
        faces=np.asarray(mesh.faces, dtype=np.int32),
        density=density,
        friction=friction,
        scale=scale,
        offset=np.asarray(com),
        repairs=repairs,
        source=source,
    )


def load_object(path: str | Path, diameter: float | None = None, density: float | None = None, friction: float | None = None, cfg: ObjectConfig = DEFAULT.objects) -> ObjectModel:
    """Load a mesh file (metres) as an object."""
    v, f = read_mesh_file(path)
    name = Path(path).stem
    try:
        return make_object(v, f, name=name, diameter=diameter, density=density, friction=friction, cfg=cfg, source=str(path))
    except ObjectError as e:  # name the file, as read_mesh_file's errors do, not just its stem
        raise ObjectError(relabelled(e, name, str(path))) from None
