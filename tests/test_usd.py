"""USD: the demo scene, the object-prim convention, every scene error, the hand USD in Newton."""

import numpy as np
import pytest
import trimesh

from bimanwarp.assets import assets_dir, demo_scene_path, load_hand_spec
from bimanwarp.errors import SceneError
from bimanwarp.usd import load_scene_objects, read_scene, write_object_stage


def test_demo_scene():
    objs = load_scene_objects(demo_scene_path())
    assert len(objs) == 1
    o = objs[0]
    assert o.name == "basin" and o.density == 2500.0 and o.friction == 3.0
    assert 0.25 < o.diameter < 0.4
    m = o.trimesh
    assert m.is_watertight and m.volume > 0
    np.testing.assert_allclose(m.center_mass, 0, atol=1e-9)


def sphere():
    s = trimesh.creation.icosphere(subdivisions=2, radius=5.0)  # 5 units
    return s.vertices, s.faces


def test_units_scale_and_attributes(tmp_path):
    from pxr import Usd, UsdGeom

    v, f = sphere()
    p = write_object_stage(tmp_path / "cm.usda", [("ball", v, f, {"density": 700.0, "friction": 0.8})], meters_per_unit=0.01)
    (o,) = load_scene_objects(p)
    assert o.diameter == pytest.approx(0.10, rel=1e-3)  # 10 cm
    assert (o.density, o.friction) == (700.0, 0.8)
    # a scale op on the prim counts, the requested diameter wins
    stage = Usd.Stage.Open(str(p))
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/ball")).AddScaleOp().Set((2.0, 2.0, 2.0))
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(p)
    assert o.diameter == pytest.approx(0.20, rel=1e-3)
    stage.GetPrimAtPath("/World/ball").CreateAttribute("bimanwarp:diameter", __import__("pxr").Sdf.ValueTypeNames.Double).Set(0.3)
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(p)
    assert o.diameter == pytest.approx(0.30, rel=1e-6)


def test_several_objects_and_quads(tmp_path):
    from pxr import Usd, UsdGeom, UsdPhysics

    b = trimesh.creation.box((0.2, 0.1, 0.1))
    v, f = sphere()
    p = write_object_stage(tmp_path / "two.usda", [("box", b.vertices, b.faces, {}), ("ball", v * 0.02, f, {})])
    stage = Usd.Stage.Open(str(p))
    # a third object made of quads, marked only by RigidBodyAPI
    xf = UsdGeom.Xform.Define(stage, "/World/crate")
    UsdPhysics.RigidBodyAPI.Apply(xf.GetPrim())
    cube = UsdGeom.Mesh.Define(stage, "/World/crate/geom")
    c = np.array([[x, y, z] for x in (0, 0.2) for y in (0, 0.2) for z in (0, 0.2)], float)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    cube.CreatePointsAttr([tuple(x) for x in c])
    cube.CreateFaceVertexCountsAttr([4] * 6)
    cube.CreateFaceVertexIndicesAttr(sum(quads, []))
    stage.GetRootLayer().Save()
    objs = load_scene_objects(p)
    assert [o.name for o in objs] == ["box", "ball", "crate"]
    assert objs[2].volume == pytest.approx(0.008, rel=1e-6)
    assert objs[2].density == 2500.0  # default from the config


def test_stage_without_objects(tmp_path):
    from pxr import Usd, UsdGeom

    p = tmp_path / "empty.usda"
    stage = Usd.Stage.CreateNew(str(p))
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="no object prims"):
        read_scene(p)


def test_object_prim_without_mesh(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    p = tmp_path / "nomesh.usda"
    stage = Usd.Stage.CreateNew(str(p))
    x = UsdGeom.Xform.Define(stage, "/World/thing")
    x.GetPrim().CreateAttribute("bimanwarp:object", Sdf.ValueTypeNames.Bool).Set(True)
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="/World/thing.*no UsdGeom.Mesh"):
        read_scene(p)


def test_malformed_mesh_prim(tmp_path):
    from pxr import Usd, UsdGeom

    b = trimesh.creation.box((0.1, 0.1, 0.1))
    p = write_object_stage(tmp_path / "bad.usda", [("box", b.vertices, b.faces, {})])
    stage = Usd.Stage.Open(str(p))
    UsdGeom.Mesh(stage.GetPrimAtPath("/World/box/mesh")).GetFaceVertexIndicesAttr().Set([0, 1, 99] * len(b.faces))
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="/World/box/mesh.*out of range"):
        read_scene(p)


def test_bad_attribute_and_unrepairable_mesh_name_the_prim(tmp_path):
    from pxr import Sdf, Usd

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    p = write_object_stage(tmp_path / "attr.usda", [("ball", s.vertices, s.faces, {"friction": 1.0})])
    stage = Usd.Stage.Open(str(p))
    stage.GetPrimAtPath("/World/ball").CreateAttribute("bimanwarp:density", Sdf.ValueTypeNames.Double).Set(-5.0)
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="/World/ball.*density"):
        read_scene(p)
    keep = s.triangles_center[:, 2] < 0.05
    p2 = write_object_stage(tmp_path / "open.usda", [("bowl", s.vertices, s.faces[keep], {})])
    with pytest.raises(SceneError, match="/World/bowl.*not a closed surface"):
        load_scene_objects(p2)


def test_not_a_stage(tmp_path):
    p = tmp_path / "x.usda"
    p.write_text("definitely not usd")
    with pytest.raises(SceneError, match="cannot open"):
        read_scene(p)
    with pytest.raises(SceneError, match="no such"):
        read_scene(tmp_path / "missing.usda")


def _usd_name(label: str) -> str:
    return label.rsplit("/", 1)[-1].removeprefix("tn__robot0").rsplit("_", 1)[0]


def test_hand_usd_loads_in_newton_with_the_same_kinematics(hand_pair):
    """The converted USD (no forearm, wrist, tendons, actuators) matches the spec's FK."""
    import newton
    import warp as wp

    b = newton.ModelBuilder()
    b.add_usd(str(assets_dir() / "shadow_hand" / "usd" / "shadow_hand_right.usda"))
    model = b.finalize("cpu")
    spec = load_hand_spec()
    assert model.body_count == spec.n_bodies and model.joint_dof_count == spec.n_joints
    usd_text = "".join(f.read_text().lower() for f in (assets_dir() / "shadow_hand" / "usd").rglob("*.usda"))
    for word in ("tendon", "actuator", "forearm", "wrj"):
        assert word not in usd_text, word
    q = np.random.default_rng(0).uniform(spec.joint_lower, spec.joint_upper)
    jq = model.joint_q.numpy()
    starts = model.joint_q_start.numpy()
    for j, label in enumerate(model.joint_label):
        name = _usd_name(label)
        if name in spec.joint_names:
            jq[starts[j]] = q[spec.joint_index(name)]
    model.joint_q.assign(jq)
    state = model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, state)
    pos_newton = {_usd_name(lbl): p[:3] for lbl, p in zip(model.body_label, state.body_q.numpy())}
    pose = np.zeros((1, hand_pair.pose_dim), np.float32)
    for h in range(2):
        pose[0, h * 31 : h * 31 + 9] = [0, 0, 0, 1, 0, 0, 0, 1, 0]
        pose[0, h * 31 + 9 : h * 31 + 31] = q
    ours = hand_pair.forward(pose).body_tf.numpy()[0, 0, :, :3]
    assert set(pos_newton) == set(spec.body_names)
    for i, name in enumerate(spec.body_names):
        np.testing.assert_allclose(pos_newton[name], ours[i], atol=1e-5, err_msg=name)
    wp.synchronize()


# ----------------------------------------------------------------------------- stages as DCC tools and Isaac Sim write them
def _mesh(stage, path, v, counts, idx):
    from pxr import UsdGeom

    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([tuple(map(float, x)) for x in v])
    m.CreateFaceVertexCountsAttr([int(c) for c in counts])
    m.CreateFaceVertexIndicesAttr([int(i) for i in idx])
    return m


def _new_stage(p, mpu=1.0):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(p))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    return stage


def test_instanceable_reference_is_read(tmp_path):
    from pxr import Sdf, UsdGeom, UsdPhysics

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    stage = _new_stage(tmp_path / "inst.usda")
    _mesh(stage, "/Protos/ball/mesh", s.vertices, [3] * len(s.faces), s.faces.ravel())
    stage.GetPrimAtPath("/Protos").SetSpecifier(Sdf.SpecifierClass)
    prim = UsdGeom.Xform.Define(stage, "/World/ball").GetPrim()
    prim.GetReferences().AddInternalReference("/Protos/ball")
    prim.SetInstanceable(True)
    UsdPhysics.RigidBodyAPI.Apply(prim)
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(tmp_path / "inst.usda")
    assert o.name == "ball" and o.diameter == pytest.approx(0.1, rel=1e-3)


def test_concave_ngons_are_ear_clipped(tmp_path):
    from pxr import UsdGeom, UsdPhysics

    # an L-shaped prism: its two caps are concave hexagons (as Blender exports n-gons)
    L = np.array([(2, 0), (2, 1), (1, 1), (1, 2), (0, 2), (0, 0)], float) * 0.05
    n, h = len(L), 0.03
    pts = np.vstack([np.c_[L, np.zeros(n)], np.c_[L, np.full(n, h)]])
    faces = [list(range(n))[::-1], list(range(n, 2 * n))] + [[i, (i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    stage = _new_stage(tmp_path / "ngon.usda")
    UsdPhysics.RigidBodyAPI.Apply(UsdGeom.Xform.Define(stage, "/World/ell").GetPrim())
    _mesh(stage, "/World/ell/mesh", pts, [len(f) for f in faces], sum(faces, []))
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(tmp_path / "ngon.usda")
    area = 3 * 0.05**2  # each cap; a fan from the first vertex would add a fold over the notch
    side = h * 8 * 0.05
    assert o.trimesh.area == pytest.approx(2 * area + side, rel=1e-6)  # float32 points
    assert o.volume == pytest.approx(area * h, rel=1e-6)
    # 1 mm above the empty notch, the surface is ~1 cm away, not 1 mm
    p = np.array([[0.07, 0.07, h + 0.001]]) - o.offset
    d = o.signed_distance(p, device="cpu")[0]
    assert float(np.ravel(d)[0]) > 0.009


def test_empty_index_list_and_nan_points_are_scene_errors(tmp_path):
    from pxr import Usd, UsdGeom

    b = trimesh.creation.box((0.1, 0.1, 0.1))
    p = write_object_stage(tmp_path / "e.usda", [("box", b.vertices, b.faces, {})])
    stage = Usd.Stage.Open(str(p))
    UsdGeom.Mesh(stage.GetPrimAtPath("/World/box/mesh")).GetFaceVertexIndicesAttr().Set([])
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="/World/box/mesh.*no points or no faces"):
        read_scene(p)
    v = b.vertices.copy()
    v[0, 0] = np.nan
    p = write_object_stage(tmp_path / "n.usda", [("box", v, b.faces, {})])
    with pytest.raises(SceneError, match="/World/box/mesh.*NaN"):
        read_scene(p)


def test_select_one_object_exclusion_and_shared_leaf_names(tmp_path):
    from pxr import Sdf, Usd

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    bowl = s.faces[s.triangles_center[:, 2] < 0.05]  # open: cannot be repaired
    p = write_object_stage(tmp_path / "two.usda", [("ball", s.vertices, s.faces, {}), ("bowl", s.vertices, bowl, {})])
    with pytest.raises(SceneError, match="bowl.*not a closed surface"):
        load_scene_objects(p)
    (o,) = load_scene_objects(p, select="ball")  # the bad prim elsewhere is not repaired
    assert o.name == "ball"
    (o,) = load_scene_objects(p, select="/World/ball")
    with pytest.raises(SceneError, match="no object named 'cup'.*ball, bowl"):
        load_scene_objects(p, select="cup")
    # bimanwarp:object = false takes a rigid body out
    stage = Usd.Stage.Open(str(p))
    stage.GetPrimAtPath("/World/bowl").GetAttribute("bimanwarp:object").Set(False)
    stage.GetRootLayer().Save()
    assert [o.name for o in load_scene_objects(p)] == ["ball"]
    # two prims of one leaf name: named by their paths, each selectable
    stage = _new_stage(tmp_path / "dup.usda")
    for parent in ("a", "b"):
        x = stage.DefinePrim(f"/World/{parent}/ball", "Xform")
        x.CreateAttribute("bimanwarp:object", Sdf.ValueTypeNames.Bool).Set(True)
        _mesh(stage, f"/World/{parent}/ball/mesh", s.vertices * (1 if parent == "a" else 1.5), [3] * len(s.faces), s.faces.ravel())
    stage.GetRootLayer().Save()
    assert [o.name for o in load_scene_objects(tmp_path / "dup.usda")] == ["World_a_ball", "World_b_ball"]
    (o,) = load_scene_objects(tmp_path / "dup.usda", select="/World/b/ball")
    assert o.diameter == pytest.approx(0.3, rel=1e-3)


def test_overrides_units_of_density_and_mass(tmp_path):
    from pxr import Usd, UsdPhysics

    v, f = sphere()  # radius 5 units
    p = write_object_stage(tmp_path / "cm.usda", [("ball", v, f, {"density": 700.0})], meters_per_unit=0.01)
    stage = Usd.Stage.Open(str(p))
    prim = stage.GetPrimAtPath("/World/ball")
    assert prim.GetAttribute("physics:density").Get() == pytest.approx(700.0 * 1e-6)  # kg per cm^3, the stage's units
    (o,) = load_scene_objects(p)
    assert o.density == pytest.approx(700.0)
    (o,) = load_scene_objects(p, density=500.0, friction=0.5)  # the CLI's --density with --usd
    assert (o.density, o.friction) == (500.0, 0.5)
    with pytest.raises(SceneError, match="diameter must be positive"):
        load_scene_objects(p, diameter=0.0)
    # physics:mass (no density): a density over the repaired volume; in grams per unit here
    mass = UsdPhysics.MassAPI(prim)
    mass.GetDensityAttr().Set(0.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 0.001)
    mass.CreateMassAttr().Set(1500.0)  # 1.5 kg
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(p)
    assert o.mass == pytest.approx(1.5, rel=1e-9)
    (o,) = load_scene_objects(p, diameter=0.2)  # rescaled: the density stays the material's
    assert o.mass == pytest.approx(1.5 * 8, rel=1e-6)  # float32 points


def test_y_up_stage_and_time_sampled_values(tmp_path):
    from pxr import UsdGeom, UsdPhysics

    b = trimesh.creation.box((0.06, 0.2, 0.08))  # tall along the Y-up stage's y
    stage = _new_stage(tmp_path / "y.usda")
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    x = UsdGeom.Xform.Define(stage, "/World/bottle")
    UsdPhysics.RigidBodyAPI.Apply(x.GetPrim())
    x.AddScaleOp().Set((2.0, 2.0, 2.0), 1.0)  # only a time sample, as animation exports write it
    m = _mesh(stage, "/World/bottle/mesh", [(0, 0, 0)], [3], [0, 0, 0])
    m.GetPointsAttr().Clear()
    m.GetPointsAttr().Set([tuple(map(float, q)) for q in b.vertices], 1.0)
    m.GetFaceVertexCountsAttr().Set([3] * len(b.faces))
    m.GetFaceVertexIndicesAttr().Set([int(i) for i in b.faces.ravel()])
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(tmp_path / "y.usda")
    ext = o.vertices.max(0) - o.vertices.min(0)
    np.testing.assert_allclose(ext, [0.12, 0.16, 0.4], rtol=1e-6)  # upright (z), twice the size
    # a stage with a time range is read at its start
    stage.SetStartTimeCode(5.0)
    stage.SetEndTimeCode(9.0)
    UsdGeom.Xformable(x).GetOrderedXformOps()[0].Set((3.0, 3.0, 3.0), 5.0)
    stage.GetRootLayer().Save()
    (o,) = load_scene_objects(tmp_path / "y.usda")
    assert o.vertices[:, 2].max() - o.vertices[:, 2].min() == pytest.approx(0.6)


def test_write_object_stage_names_duplicates_and_an_open_file(tmp_path):
    from pxr import Usd

    b = trimesh.creation.box((0.1, 0.1, 0.1))
    p = write_object_stage(tmp_path / "o.usda", [("my box", b.vertices, b.faces, {}), ("3d", b.vertices * 2, b.faces, {})])
    assert [s.prim_path for s in read_scene(p)] == ["/World/my_box", "/World/_d"]
    stage = Usd.Stage.Open(str(p))  # held open while the file is written again
    write_object_stage(p, [("box", b.vertices, b.faces, {})])
    assert [s.prim_path for s in read_scene(p)] == ["/World/box"]
    assert stage.GetPrimAtPath("/World/box")  # the open stage sees the new file
    with pytest.raises(SceneError, match="/World/a_b"):
        write_object_stage(tmp_path / "d.usda", [("a b", b.vertices, b.faces, {}), ("a_b", b.vertices, b.faces, {})])


def test_grasp_arrays_strings_lengths_and_reshaped_keys(tmp_path, hand_pair):
    from tests.grasp_files import box_grasps

    from bimanwarp.errors import BimanwarpError
    from bimanwarp.usd import read_grasp_arrays, write_grasp_arrays, write_grasps

    p = write_grasps(tmp_path / "g.usda", box_grasps(hand_pair), hands=hand_pair)
    write_grasp_arrays(p, {"valid:reason": np.array(["ok", "slipped", "ok"], dtype=object), "valid:x": np.ones((3, 2))})
    write_grasp_arrays(p, {"valid:x": np.arange(3.0)})  # the same key again, now 1-D
    got = read_grasp_arrays(p)
    assert list(got["reason"]) == ["ok", "slipped", "ok"]
    np.testing.assert_array_equal(got["x"], [0.0, 1.0, 2.0])
    with pytest.raises(BimanwarpError, match="5 rows, the stage 3 grasps"):
        write_grasp_arrays(p, {"valid:y": np.zeros(5)})
