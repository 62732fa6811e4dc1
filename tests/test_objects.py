"""Objects: repair, scaling, mass properties, SDF vs trimesh, and every bad-input error."""

import numpy as np
import pytest
import trimesh
import warp as wp

from bimanwarp.errors import ObjectError
from bimanwarp.kernels import sdf as ksdf
from bimanwarp.objects import count_self_intersections, diameter_of, load_object, make_object


def overlapping_boxes():
    """A procedural 'convex decomposition' output: three overlapping boxes, one file."""
    a = trimesh.creation.box((0.20, 0.10, 0.08))
    b = trimesh.creation.box((0.08, 0.22, 0.08))
    b.apply_translation((0.03, 0.02, 0.01))
    c = trimesh.creation.box((0.05, 0.05, 0.16))
    c.apply_translation((-0.06, -0.01, 0.03))
    return trimesh.util.concatenate([a, b, c])


def sdf_reference(mesh: trimesh.Trimesh, p):
    closest, dist, tri = trimesh.proximity.closest_point(mesh, p)
    inside = mesh.contains(p)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)
    return np.where(inside, -dist, dist), bary, mesh.face_normals[tri]


def test_overlapping_pieces_are_detected_and_repaired():
    raw = overlapping_boxes()
    assert raw.is_watertight  # trimesh is fooled ...
    n, _ = count_self_intersections(raw.vertices, raw.faces)
    assert n > 0  # ... our check is not
    obj = make_object(raw.vertices, raw.faces, "boxes")
    assert any("union of 3 pieces" in r for r in obj.repairs)
    m = obj.trimesh
    assert m.is_watertight and m.is_winding_consistent
    assert count_self_intersections(m.vertices, m.faces)[0] == 0
    # the union's volume is less than the sum of the pieces (they overlapped)
    assert obj.volume < sum(p.volume for p in raw.split(only_watertight=False)) - 1e-5
    # reference volume of the union by Monte Carlo on the pieces
    rng = np.random.default_rng(0)
    lo, hi = raw.bounds
    pts = rng.uniform(lo, hi, size=(200_000, 3))
    inside_any = np.zeros(len(pts), bool)
    for p in raw.split(only_watertight=False):
        inside_any |= p.contains(pts)
    mc = inside_any.mean() * np.prod(hi - lo)
    assert abs(obj.volume - mc) / mc < 0.02


def test_clean_mesh_needs_no_repair_and_keeps_volume():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    obj = make_object(s.vertices, s.faces, "sphere")
    assert obj.repairs == []
    assert obj.diameter == pytest.approx(0.2, rel=1e-6)
    np.testing.assert_allclose(obj.vertices.mean(0), 0, atol=1e-6)  # centred at the centre of mass
    assert obj.volume == pytest.approx(s.volume, rel=1e-9)


def test_inward_and_inconsistent_faces_are_reoriented_and_reported():
    """A box with every face turned inward, or one face turned, comes out as the clean box (outward, positive
    volume, the same signed distances) and its repairs say so; the clean box reports none."""
    b = trimesh.creation.box((0.2, 0.1, 0.15))
    clean = make_object(b.vertices, b.faces, "box")
    one = b.faces.copy()
    one[0] = one[0][::-1]
    probe = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2], [0.09, 0.0, 0.0]])
    for faces in (b.faces[:, ::-1], one):
        obj = make_object(b.vertices, faces, "box")
        assert obj.repairs == ["reoriented faces (normals made outward and consistent)"]
        assert obj.volume == pytest.approx(clean.volume, rel=1e-9)
        np.testing.assert_allclose(obj.signed_distance(probe)[0], clean.signed_distance(probe)[0], atol=1e-6)


def test_scale_to_diameter_mass_and_inertia():
    box = trimesh.creation.box((300.0, 200.0, 100.0))  # millimetres
    with pytest.raises(ObjectError, match="wrong units"):
        make_object(box.vertices, box.faces, "mm_box")
    target = 0.25
    obj = make_object(box.vertices, box.faces, "box", diameter=target, density=1000.0)
    assert obj.diameter == pytest.approx(target, rel=1e-6)
    s = target / np.sqrt(300**2 + 200**2 + 100**2)
    a, b, c = 300 * s, 200 * s, 100 * s
    m = a * b * c * 1000.0
    assert obj.mass == pytest.approx(m, rel=1e-6)
    np.testing.assert_allclose(np.diag(obj.inertia), m / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b]), rtol=1e-6)


def test_diameter_definition():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(500, 3))
    brute = max(np.linalg.norm(p - q) for p in pts for q in pts)
    assert diameter_of(pts) == pytest.approx(brute, rel=1e-12)


@pytest.mark.parametrize("kind", ["sphere", "union"])
def test_sdf_matches_trimesh(kind):
    if kind == "sphere":
        raw = trimesh.creation.icosphere(subdivisions=3, radius=0.12)
    else:
        raw = overlapping_boxes()
    obj = make_object(raw.vertices, raw.faces, kind)
    ref_mesh = obj.trimesh
    rng = np.random.default_rng(1)
    lo, hi = ref_mesh.bounds
    pts = np.concatenate([
        rng.uniform(lo - 0.05, hi + 0.05, size=(1500, 3)),
        ref_mesh.sample(500, seed=2) + rng.normal(scale=0.003, size=(500, 3)),  # near the surface
    ])
    d, n, c = obj.signed_distance(pts, device="cpu")
    d_ref, bary, fn_ref = sdf_reference(ref_mesh, pts)
    np.testing.assert_allclose(d, d_ref, atol=1e-5)
    bad = (np.sign(d) != np.sign(d_ref)) & (np.abs(d_ref) > 1e-6)  # float32 ties on the surface
    assert not bad.any(), (d[bad], d_ref[bad], pts[bad])
    # normals: away from edges (closest point well inside a face) they equal the face normal
    interior = (bary.min(axis=1) > 0.02) & (np.abs(d_ref) > 1e-4)
    assert interior.sum() > 300
    np.testing.assert_allclose(n[interior], fn_ref[interior], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)


def test_surface_points_on_surface():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    obj = make_object(s.vertices, s.faces, "sphere")
    p, nrm = obj.surface_points(256, seed=0)
    d, _, _ = obj.signed_distance(p)
    assert p.shape == (256, 3) and np.abs(d).max() < 1e-6
    assert np.all(np.einsum("ij,ij->i", p, nrm) > 0)  # outward
    np.testing.assert_array_equal(p, obj.surface_points(256, seed=0)[0])  # seeded


# ----------------------------------------------------------------------------- bad input
def test_empty_mesh():
    with pytest.raises(ObjectError, match="empty"):
        make_object(np.zeros((0, 3)), np.zeros((0, 3), int), "empty")


def test_nan_vertices():
    s = trimesh.creation.box((0.1, 0.1, 0.1))
    v = s.vertices.copy()
    v[2, 1] = np.nan
    with pytest.raises(ObjectError, match="has 1 vertex with NaN"):
        make_object(v, s.faces, "nan")


def test_open_surface_cannot_be_repaired():
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    keep = s.triangles_center[:, 2] < 0.05  # cut off a cap: a bowl-shaped open surface
    with pytest.raises(ObjectError, match=r"not a closed surface \([1-9]\d* open edges, 0 edges shared by more"):
        make_object(s.vertices, s.faces[keep], "open")


def test_edge_shared_by_four_faces_is_named():
    """Two cubes touching along one edge: no open edge, but that edge belongs to four faces (non-manifold); the
    error counts it instead of reporting zero bad edges."""
    a = trimesh.creation.box((0.1, 0.1, 0.1))
    b = trimesh.creation.box((0.1, 0.1, 0.1))
    b.apply_translation((0.1, 0.1, 0.0))
    m = trimesh.util.concatenate([a, b])
    with pytest.raises(ObjectError, match=r"\(0 open edges, [1-9]\d* edges? shared by more than two faces\)"):
        make_object(m.vertices, m.faces, "edge_touch")


def test_single_self_crossing_piece_cannot_be_repaired():
    # a closed, connected cube with one corner pushed through the opposite faces
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    v = box.vertices.copy()
    v[np.argmax(v.sum(1))] = [-0.02, -0.02, -0.09]
    assert trimesh.Trimesh(v, box.faces).is_watertight  # trimesh calls it watertight
    with pytest.raises(ObjectError, match="intersects itself"):
        make_object(v, box.faces, "crossing")


def test_zero_volume():
    sheet = trimesh.creation.box((0.1, 0.1, 1e-7))  # closed, but flat
    with pytest.raises(ObjectError, match="zero volume"):
        make_object(sheet.vertices, sheet.faces, "flat")
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2], [0, 2, 1], [1, 2, 3]])  # a double-sided square
    with pytest.raises(ObjectError, match="not a closed surface|volume"):
        make_object(v, f, "square")


def test_bad_indices():
    with pytest.raises(ObjectError, match="out of range"):
        make_object(np.zeros((3, 3)), np.array([[0, 1, 5]]), "idx")


def test_not_a_mesh_file(tmp_path):
    p = tmp_path / "notes.obj"
    p.write_text("this is not a mesh\n")
    with pytest.raises(ObjectError, match="no triangle mesh|cannot read"):
        load_object(p)
    q = tmp_path / "data.stl"
    q.write_bytes(b"\x00\x01garbage" * 10)
    with pytest.raises(ObjectError, match="no triangle mesh|cannot read"):
        load_object(q)
    with pytest.raises(ObjectError, match="no such file"):
        load_object(tmp_path / "missing.ply")


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb"])
def test_mesh_formats(tmp_path, suffix):
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    p = tmp_path / f"sphere{suffix}"
    s.export(p)
    obj = load_object(p, diameter=0.3)
    assert obj.diameter == pytest.approx(0.3, rel=1e-5)
    assert obj.name == "sphere"


def test_glb_is_read_y_up(tmp_path):
    b = trimesh.creation.box((0.1, 0.3, 0.2))  # tall along glTF's up axis, y
    b.export(tmp_path / "bottle.glb")
    obj = load_object(tmp_path / "bottle.glb")
    np.testing.assert_allclose(obj.vertices.max(0) - obj.vertices.min(0), [0.1, 0.2, 0.3], rtol=1e-6)  # upright in z
    b.export(tmp_path / "bottle.obj")  # OBJ has no up axis: as written
    obj = load_object(tmp_path / "bottle.obj")
    np.testing.assert_allclose(obj.vertices.max(0) - obj.vertices.min(0), [0.1, 0.3, 0.2], rtol=1e-6)


@wp.kernel
def _bounds(grid: ksdf.SdfGrid, pts: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    out[i] = ksdf.sdf_bounds(grid, pts[i])


def test_sdf_bounds_contain_the_sdf():
    """The grid's (lower, upper) bound holds everywhere -- inside the grid, near the surface, in
    the margin and outside the grid box -- and is tight near the surface (the query cull)."""
    raw = overlapping_boxes()
    obj = make_object(raw.vertices, raw.faces, "boxes")
    m = obj.trimesh
    lo, hi = m.bounds
    rng = np.random.default_rng(4)
    surf = m.sample(1000, seed=5)
    pts = np.concatenate([rng.uniform(lo - 0.1, hi + 0.1, size=(3000, 3)), surf + rng.normal(scale=0.004, size=(1000, 3))])
    d, _, _ = obj.signed_distance(pts, device="cpu")
    out = wp.zeros(len(pts), dtype=wp.vec2, device="cpu")
    wp.launch(_bounds, dim=len(pts), inputs=[obj.sdf_grid("cpu"), wp.array(pts.astype(np.float32), dtype=wp.vec3, device="cpu")],
              outputs=[out], device="cpu")
    b = out.numpy()
    assert np.all(b[:, 0] <= d + 1e-5) and np.all(d <= b[:, 1] + 1e-5)
    near = np.abs(d[3000:]) < 0.004
    cell = obj.sdf_grid("cpu").cell
    assert np.median(d[3000:][near] - b[3000:, 0][near]) < 0.5 * cell  # well under the nearest node's half-diagonal


def test_object_config_tolerances_reach_the_repair():
    from dataclasses import replace

    from bimanwarp.config import DEFAULT
    from bimanwarp.objects import make_manifold

    # a box with one corner pushed 0.1 mm through the opposite face: crossings at the default tolerance
    b = trimesh.creation.box((0.1, 0.1, 0.1))
    v = b.vertices.copy()
    v[np.argmax(v.sum(1))] = [0.05, 0.05, -0.0501]
    with pytest.raises(ObjectError, match="intersects itself"):
        make_manifold(v, b.faces)
    assert count_self_intersections(v, b.faces, tolerance=1e-2)[0] == 0
    make_manifold(v, b.faces, cfg=replace(DEFAULT.objects, self_intersection_tolerance=1e-2))  # the repair counts as the count does
    # the top face 10 um off the sides (a crack): closed by a merge_tolerance above it, not by default
    c = trimesh.creation.box((0.1, 0.1, 0.1))
    v = c.vertices[c.faces].reshape(-1, 3)  # every triangle its own three vertices
    top = np.repeat((c.vertices[c.faces][:, :, 2] > 0).all(1), 3)
    v[top] += [1e-5, 0.0, 0.0]
    f = np.arange(len(v)).reshape(-1, 3)
    with pytest.raises(ObjectError, match="not a closed surface"):
        make_manifold(v, f)
    mesh, repairs = make_manifold(v, f, cfg=replace(DEFAULT.objects, merge_tolerance=1e-4))
    assert mesh.is_watertight and any("merged" in r for r in repairs)
