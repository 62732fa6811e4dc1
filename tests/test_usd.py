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
