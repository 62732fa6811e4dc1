"""GraspSet: npz and USD round trips, the USD layout (posed links, shared prototypes, mirror), bad input."""

import numpy as np
import pytest

from bimanwarp.assets import demo_scene_path
from bimanwarp.errors import BimanwarpError, SceneError
from bimanwarp.grasps import ENERGY_TERMS, GraspSet
from bimanwarp.usd import PROTOTYPES_PATH, check_usd, load_scene_objects, read_grasps, read_scene, write_grasps

B = 5


@pytest.fixture(scope="module")
def obj():
    return load_scene_objects(demo_scene_path())[0]


@pytest.fixture(scope="module")
def grasps(hand_pair, obj):
    rng = np.random.default_rng(7)
    pose = hand_pair.random_pose(B, seed=3)
    # grasp 1: left = mirror of right (both roots identity, same joints)
    q = rng.uniform(hand_pair.joint_lower, hand_pair.joint_upper)
    pose[1] = hand_pair.make_pose(np.zeros((1, 2, 3)), np.broadcast_to(np.eye(3), (1, 2, 3, 3)), np.stack([q, q])[None])[0]
    n_cc = len(hand_pair.spec.contact_candidates)
    return GraspSet.from_object(
        obj, pose, rng.integers(0, n_cc, (B, 8)), rng.normal(size=B), {k: rng.normal(size=B) for k in ENERGY_TERMS},
        {"seed": 3, "steps": 0, "device": "cpu", "config": {"w": [1.0, 2.0]}, "version": "test"},
    )


@pytest.fixture(scope="module", params=["timeline", "grid"])
def stage_file(request, tmp_path_factory, grasps, hand_pair):
    return request.param, write_grasps(tmp_path_factory.mktemp("usd") / f"g_{request.param}.usda", grasps, hand_pair, layout=request.param)


def assert_same(a: GraspSet, b: GraspSet, mesh_atol=0.0):
    for k in ("pose", "contacts", "energy", "object_faces"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        assert getattr(a, k).dtype == getattr(b, k).dtype
    assert a.terms.keys() == b.terms.keys()
    for k in a.terms:
        np.testing.assert_array_equal(a.terms[k], b.terms[k])
    np.testing.assert_allclose(a.object_vertices, b.object_vertices, rtol=0, atol=mesh_atol)
    assert (a.object_name, a.object_density, a.object_friction, a.object_scale, a.meta) == (b.object_name, b.object_density, b.object_friction, b.object_scale, b.meta)
    assert a.equals(b, mesh_atol)


def test_graspset_basics(grasps):
    assert len(grasps) == B and grasps.pose.dtype == np.float32 and grasps.contacts.dtype == np.int32
    assert list(grasps.terms) == list(ENERGY_TERMS)
    sub = grasps.select([3, 1])
    assert len(sub) == 2 and np.array_equal(sub.pose, grasps.pose[[3, 1]]) and np.array_equal(sub.terms["fc"], grasps.terms["fc"][[3, 1]])
    assert len(grasps.select(2)) == 1 and len(grasps.select(grasps.energy > 0)) == int((grasps.energy > 0).sum())


def test_object_model_gives_back_the_object(grasps, obj):
    back = grasps.object_model()
    assert (back.name, back.density, back.friction) == (obj.name, obj.density, obj.friction)
    np.testing.assert_allclose(back.vertices, obj.vertices, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(back.faces, obj.faces)
    assert abs(back.volume - obj.volume) < 1e-9


def test_npz_round_trip(tmp_path, grasps):
    p = grasps.save_npz(tmp_path / "g.npz")
    assert_same(GraspSet.load_npz(p), grasps)


def test_npz_errors(tmp_path, grasps):
    with pytest.raises(BimanwarpError, match="no such"):
        GraspSet.load_npz(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(BimanwarpError, match="not a readable"):
        GraspSet.load_npz(tmp_path / "bad.npz")
    grasps.save_npz(tmp_path / "g.npz")
    d = dict(np.load(tmp_path / "g.npz"))
    del d["energy"]
    np.savez(tmp_path / "partial.npz", **d)
    with pytest.raises(BimanwarpError, match="lacks energy"):
        GraspSet.load_npz(tmp_path / "partial.npz")


def test_bad_shapes(grasps):
    base = dict(pose=grasps.pose, contacts=grasps.contacts, energy=grasps.energy, terms=grasps.terms, object_name="x",
                object_vertices=grasps.object_vertices, object_faces=grasps.object_faces, object_density=1.0, object_friction=1.0, object_scale=1.0)
    GraspSet(**base)
    for k, bad in [("pose", grasps.pose[:, :61]), ("contacts", grasps.contacts[:-1]), ("contacts", grasps.contacts[:, :7]),
                   ("energy", grasps.energy[:, None]), ("terms", {"fc": grasps.energy[:2]}), ("terms", {"nope": grasps.energy}),
                   ("object_vertices", grasps.object_vertices[:, :2]), ("object_faces", grasps.object_faces + 10**6),
                   ("contacts", grasps.contacts * 0.5), ("meta", {"x": object()})]:
        with pytest.raises(BimanwarpError):
            GraspSet(**{**base, k: bad})


def test_usd_round_trip_and_compliance(stage_file, grasps, obj):
    layout, path = stage_file
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # nothing else written
    assert_same(read_grasps(path), grasps, mesh_atol=1e-7)
    assert check_usd(path) == []
    # read_scene finds the object prim (once, also in the grid layout)
    (so,) = read_scene(path)
    assert so.prim_path == "/World/object" and so.density == obj.density and so.friction == obj.friction


def test_usd_link_transforms(stage_file, grasps, hand_pair):
    from pxr import Gf, Usd, UsdGeom

    layout, path = stage_file
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    tf = hand_pair.forward(grasps.pose, points=()).body_tf.numpy()
    names = hand_pair.spec.body_names
    if layout == "timeline":
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, B - 1)
    for b in range(B):
        cache = UsdGeom.XformCache(b)
        root = _root(layout, b)
        offset = np.array(cache.GetLocalToWorldTransform(stage.GetPrimAtPath(root)).ExtractTranslation())
        assert layout == "timeline" or b == 0 or np.linalg.norm(offset) > 2 * 0.3  # grid cells >= 2.5 diameters apart
        for h, side in enumerate(("right", "left")):
            for k, name in enumerate(names):
                M = cache.GetLocalToWorldTransform(stage.GetPrimAtPath(f"{root}/{side}/{name}"))
                x, y, z, w = tf[b, h, k, 3:].astype(float)
                want = Gf.Matrix4d(Gf.Rotation(Gf.Quatd(w, x, y, z)), Gf.Vec3d(*(tf[b, h, k, :3].astype(float) + offset)))
                np.testing.assert_allclose(np.array(M), np.array(want), atol=1e-5)


def test_prototypes_stored_once(stage_file, hand_pair):
    from pxr import Sdf, Usd, UsdGeom

    layout, path = stage_file
    layer = Sdf.Layer.FindOrOpen(str(path))
    mesh_specs = []
    layer.Traverse(layer.pseudoRoot.path, lambda p: mesh_specs.append(p) if p.IsPrimPath() and layer.GetPrimAtPath(p).typeName == "Mesh" else None)
    n_proto = len({(v["file"], tuple(v["scale"])) for v in hand_pair.spec.visual})
    assert n_proto == 9 and len(mesh_specs) == 2 * n_proto + 1  # right + left prototypes + the object
    assert sum(str(p).startswith(PROTOTYPES_PATH + "/") for p in mesh_specs) == 2 * n_proto
    stage = Usd.Stage.Open(str(path))
    assert not stage.GetPrimAtPath(PROTOTYPES_PATH).IsDefined()  # an over: never drawn
    for name in ("F1", "knuckle", "lfmetacarpal", "TH2_z"):  # closed meshes: outward winding on both sides
        vols = []
        for side in ("right", "left"):
            m = UsdGeom.Mesh(stage.GetPrimAtPath(f"{PROTOTYPES_PATH}/{side}_{name}"))
            v = np.asarray(m.GetPointsAttr().Get(), dtype=np.float64)[np.asarray(m.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)]
            vols.append(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)
        assert vols[0] > 0 and vols[1] == pytest.approx(vols[0], rel=1e-5)
    drawn = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    n_cells = 1 if layout == "timeline" else B
    assert len(drawn) == 1 + n_cells * 2 * len(hand_pair.spec.visual) + (n_cells if layout == "grid" else 0)


def _root(layout: str, b: int) -> str:
    return "/World/grasps/timeline" if layout == "timeline" else f"/World/grasps/g{b:04d}"


def _world_points(stage, prim_path: str, time: int, origin: str) -> np.ndarray:
    """World points of every mesh at or below prim_path, relative to the origin of prim ``origin``."""
    from pxr import Usd, UsdGeom

    cache = UsdGeom.XformCache(time)
    out = []
    for p in Usd.PrimRange(stage.GetPrimAtPath(prim_path)):
        if p.IsA(UsdGeom.Mesh):
            pts = np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(), dtype=np.float64)
            out.append((np.c_[pts, np.ones(len(pts))] @ np.array(cache.GetLocalToWorldTransform(p)))[:, :3])
    return np.concatenate(out) - np.array(cache.GetLocalToWorldTransform(stage.GetPrimAtPath(origin)).ExtractTranslation())


def test_left_mesh_is_reflection(stage_file):
    from pxr import Usd

    layout, path = stage_file
    stage = Usd.Stage.Open(str(path))
    b = 1  # left pose = mirror of the right one
    root = _root(layout, b)
    for link in ("palm", "ffdistal", "lfmetacarpal", "thmiddle"):
        r = _world_points(stage, f"{root}/right/{link}", b, root)
        lft = _world_points(stage, f"{root}/left/{link}", b, root)
        assert len(r) == len(lft) > 50
        np.testing.assert_allclose(lft.min(0), [-r.max(0)[0], *r.min(0)[1:]], atol=1e-6)
        np.testing.assert_allclose(lft.max(0), [-r.min(0)[0], *r.max(0)[1:]], atol=1e-6)
        np.testing.assert_allclose(np.sort(lft[:, 0]), np.sort(-r[:, 0]), atol=1e-6)


def test_meshes_cover_hand_points(stage_file, grasps, hand_pair):
    """The posed visual meshes sit on the FK point sets (sampled on the collision geometry)."""
    from pxr import Usd

    layout, path = stage_file
    stage = Usd.Stage.Open(str(path))
    surface = hand_pair.forward(grasps.pose).surface_points.numpy()
    for b in (0, 3):
        for h, side in enumerate(("right", "left")):
            mesh = _world_points(stage, f"{_root(layout, b)}/{side}", b, _root(layout, b))
            d = np.sqrt(np.min(((surface[b, h][:, None, :] - mesh[None, ::2]) ** 2).sum(-1), axis=1))
            assert np.median(d) < 0.006 and np.percentile(d, 95) < 0.015, (side, np.median(d), np.percentile(d, 95))


def test_usd_errors(tmp_path, grasps, hand_pair):
    with pytest.raises(SceneError, match="not a bimanwarp grasp stage"):
        read_grasps(demo_scene_path())
    with pytest.raises(SceneError, match="no such"):
        read_grasps(tmp_path / "missing.usda")
    with pytest.raises(BimanwarpError, match="layout"):
        write_grasps(tmp_path / "x.usda", grasps, hand_pair, layout="spiral")
    with pytest.raises(BimanwarpError, match="empty"):
        write_grasps(tmp_path / "x.usda", grasps.select([]), hand_pair)
    # a damaged stage: pose shape does not match the values
    from pxr import Gf, Usd

    p = write_grasps(tmp_path / "d.usda", grasps.select([0, 1]), hand_pair)
    stage = Usd.Stage.Open(str(p))
    stage.GetPrimAtPath("/World/grasps").GetAttribute("bimanwarp:poseShape").Set(Gf.Vec2i(3, 62))
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="poseShape|values"):
        read_grasps(p)


def test_check_usd_reports_problems(tmp_path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))  # no upAxis, metersPerUnit, defaultPrim
    UsdGeom.Mesh.Define(stage, "/a")
    UsdGeom.Mesh.Define(stage, "/a/b").CreateExtentAttr([(0, 0, 0), (1, 1, 1)])  # nested gprim, wrong extent
    stage.GetRootLayer().Save()
    text = "\n".join(check_usd(tmp_path / "bad.usda"))
    for what in ("upAxis", "metersPerUnit", "defaultPrim", "/a/b", "extent"):
        assert what in text
