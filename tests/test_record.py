"""Lift-test recordings: ``validate.record_grasp`` + ``usd.write_recording`` (Warp CPU, a short run)."""

import numpy as np
import pytest

from bimanwarp.config import DEFAULT_VALIDATION, TRIAL_DIRECTIONS
from bimanwarp.errors import BimanwarpError
from bimanwarp.grasps import ENERGY_TERMS, GraspSet
from bimanwarp.usd import PROTOTYPES_PATH, RECORDING_PATH, check_usd, trial_name, write_recording
from bimanwarp.validate import record_grasp
from tests.conftest import palms_on_box

STEPS = 6


@pytest.fixture(scope="module")
def grasps(box, hand_pair):
    """Grasp 0: palms 5 cm off the box (it falls), grasp 1: palms squeezing it 1 mm."""
    pose = np.concatenate([palms_on_box(hand_pair, 0.05), palms_on_box(hand_pair, -0.001)])
    B = len(pose)
    return GraspSet.from_object(box, pose, np.zeros((B, 8), int), np.zeros(B), {k: np.zeros(B) for k in ENERGY_TERMS}, {})


@pytest.fixture(scope="module")
def recorded(box, grasps, hand_pair):
    traj, labels = record_grasp(box, grasps, 0, DEFAULT_VALIDATION, device="cpu", hands=hand_pair, steps=STEPS)
    return traj, labels


@pytest.fixture(scope="module")
def stage_file(tmp_path_factory, grasps, recorded, hand_pair):
    traj, labels = recorded
    return write_recording(tmp_path_factory.mktemp("rec") / "rec.usda", grasps, 0, traj, labels, hands=hand_pair)


def test_record_grasp_shape_and_frames(recorded, grasps, hand_pair):
    traj, labels = recorded
    nb = hand_pair.n_bodies
    assert traj.shape == (STEPS + 1, 6, 2 * nb + 1, 7) and labels[-1] == "object"
    # t = 0: every link where HandPair.forward puts it (both hands, the left one mirrored), in all six worlds
    tf = hand_pair.forward(grasps.pose[:1], points=()).body_tf.numpy()[0]  # (2, NB, 7)
    for h, side in enumerate(("right", "left")):
        idx = [labels.index(f"{side}/{b}") for b in hand_pair.hands[h].spec.body_names]
        got = traj[0][:, idx]  # (6, NB, 7)
        np.testing.assert_allclose(got[..., :3], np.broadcast_to(tf[h, :, :3], got[..., :3].shape), atol=1e-5)
        dots = np.abs(np.sum(got[..., 3:] * tf[h, :, 3:], axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-5)
    # grasp 0 does not touch the box: it falls along each trial's gravity
    d = traj[-1, :, -1, :3] - traj[0, :, -1, :3]
    cos = np.sum(d * np.asarray(TRIAL_DIRECTIONS), axis=1) / np.linalg.norm(d, axis=1)
    assert np.all(cos > 0.99)


def test_stage_layout_and_time_samples(stage_file, recorded, grasps, hand_pair):
    from pxr import Usd, UsdGeom

    traj, labels = recorded
    assert check_usd(stage_file) == []
    stage = Usd.Stage.Open(str(stage_file))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (0, STEPS, 60)
    rec = stage.GetPrimAtPath(RECORDING_PATH)
    assert rec.GetAttribute("bimanwarp:format").Get() == "bimanwarp.recording/1"
    assert rec.GetAttribute("bimanwarp:graspIndex").Get() == 0
    np.testing.assert_array_equal(np.asarray(rec.GetAttribute("bimanwarp:pose").Get()), grasps.pose[0])
    names = [trial_name(d) for d in TRIAL_DIRECTIONS]
    assert names == ["-x", "+x", "-y", "+y", "-z", "+z"]
    assert list(rec.GetAttribute("bimanwarp:trialNames").Get()) == names
    # meshes stored once: the object and every hand visual are prototypes, referenced per trial
    mesh_specs = []
    stage.GetRootLayer().Traverse("/", lambda q: mesh_specs.append(q) if q.IsPrimPath() and stage.GetRootLayer().GetPrimAtPath(q).typeName == "Mesh" else None)
    assert all(str(q).startswith(PROTOTYPES_PATH + "/") for q in mesh_specs) and f"{PROTOTYPES_PATH}/object" in map(str, mesh_specs)
    n_protos = len({(v["file"], tuple(v["scale"]), bool(v.get("mirror", False))) for h in hand_pair.hands for v in h.spec.visual})
    assert len(mesh_specs) == 1 + n_protos
    cache = lambda t: UsdGeom.XformCache(t)  # noqa: E731
    xs = []
    for k, name in enumerate(names):
        cell = stage.GetPrimAtPath(f"{RECORDING_PATH}/trial{k}")
        assert cell.GetAttribute("bimanwarp:trial").Get() == name
        np.testing.assert_allclose(np.asarray(cell.GetAttribute("bimanwarp:loadDirection").Get()), TRIAL_DIRECTIONS[k])
        offset = np.asarray(cell.GetAttribute("xformOp:translate").Get())
        xs.append(offset[0])
        obj = stage.GetPrimAtPath(f"{RECORDING_PATH}/trial{k}/object")
        assert obj.GetChild("mesh").IsA(UsdGeom.Mesh)
        for t in (0, 3, STEPS):
            p = np.asarray(obj.GetAttribute("xformOp:translate").Get(t))
            np.testing.assert_allclose(p, traj[t, k, -1, :3], atol=1e-5)
            q = obj.GetAttribute("xformOp:orient").Get(t)
            np.testing.assert_allclose([q.GetReal(), *q.GetImaginary()], traj[t, k, -1, [6, 3, 4, 5]], atol=1e-5)
            # world position of the object = trial offset + recorded position
            M = np.array(cache(t).GetLocalToWorldTransform(obj))
            np.testing.assert_allclose(M[3, :3], offset + traj[t, k, -1, :3], atol=1e-5)
            j = labels.index("left/" + hand_pair.hands[1].spec.body_names[5])
            link = stage.GetPrimAtPath(f"{RECORDING_PATH}/trial{k}/left/{hand_pair.hands[1].spec.body_names[5]}")
            np.testing.assert_allclose(np.asarray(link.GetAttribute("xformOp:translate").Get(t)), traj[t, k, j, :3], atol=1e-5)
        d = cell.GetAttribute("bimanwarp:displacement").Get(STEPS)
        assert d == pytest.approx(np.linalg.norm(traj[-1, k, -1, :3] - traj[0, k, -1, :3]), abs=1e-9)
    assert np.all(np.diff(xs) > 2 * 0.2)  # side by side, ~2.5 diameters apart
    arrow = stage.GetPrimAtPath(f"{RECORDING_PATH}/trial0/load/head")
    assert arrow.IsA(UsdGeom.Cone)


def test_five_dim_trajectory_and_errors(tmp_path, grasps, recorded, hand_pair):
    traj, labels = recorded
    p = write_recording(tmp_path / "r.usdc", grasps, 1, traj[:, None], labels, trial_names=list("abcdef"), fps=30, hands=hand_pair)
    from pxr import Usd

    st = Usd.Stage.Open(str(p))
    assert st.GetTimeCodesPerSecond() == 30 and st.GetPrimAtPath(f"{RECORDING_PATH}/trial2").GetAttribute("bimanwarp:trial").Get() == "c"
    with pytest.raises(BimanwarpError, match="body labels"):
        write_recording(tmp_path / "x.usda", grasps, 0, traj, labels[:-1], hands=hand_pair)
    with pytest.raises(BimanwarpError, match="missing"):
        write_recording(tmp_path / "x.usda", grasps, 0, traj, [*labels[:-1], "thing"], hands=hand_pair)
    with pytest.raises(BimanwarpError, match="index"):
        write_recording(tmp_path / "x.usda", grasps, 5, traj, labels, hands=hand_pair)
    with pytest.raises(BimanwarpError, match="must end"):
        write_recording(tmp_path / "x.txt", grasps, 0, traj, labels, hands=hand_pair)
    with pytest.raises(BimanwarpError, match="index"):
        record_grasp(None, grasps, 7, hands=hand_pair)
