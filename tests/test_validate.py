"""Physics validation (Warp CPU, MuJoCo-Warp): lift test, penetration check, result classes.

One Newton model per object is built once per module (``lift_box``); the expensive full-protocol
runs (2 s = 120 control steps, 6 trials) are shared by the tests through module fixtures.
"""

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from bimanwarp.config import DEFAULT_VALIDATION, TRIAL_DIRECTIONS
from bimanwarp.objects import make_object
from tests.conftest import PALM_HALF_THICKNESS, BOX, palms_on_box
from bimanwarp.validate import (
    LiftTest, classify, closed_targets, collision_points, convex_decomposition, penetration_depths,
    PenetrationChecker, quat_xyzw_from_matrix, validate,
)

CFG = DEFAULT_VALIDATION
#: MuJoCo-Warp's detection every substep (the default before 2026-12-24), against the default's one pass per control step
EVERY_SUBSTEP = replace(CFG, lift=replace(CFG.lift, collide_every=1))


@pytest.fixture(scope="module")
def lift_box(box, hand_pair):
    return LiftTest(box, hand_pair, 2, CFG, device="cpu")


@pytest.fixture(scope="module")
def box_result(box, hand_pair, box_grasps, lift_box):
    return validate(box, box_grasps, hand_pair, CFG, lift_test=lift_box)


def test_quat_xyzw_from_matrix_every_branch():
    """The batched Shepperd conversion: each of its four branches (trace > 0; m00, m11, m22 largest: the half turns)
    gives the quaternion back (up to sign; w >= 0), and batch shapes are kept."""
    from bimanwarp.hand import quat_to_matrix

    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    half_turns = np.array([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1e-3, 1, 0.2, 0], [1, 0, 0, 0]])  # w, x, y, z
    q = np.concatenate([q, half_turns])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = quat_to_matrix(q)
    xyzw = quat_xyzw_from_matrix(R)
    ref = np.concatenate([q[:, 1:], q[:, :1]], axis=1) * np.where(q[:, :1] < 0, -1.0, 1.0)
    hits = ~((xyzw[:, 3] == 0) & (ref[:, 3] == 0))  # a half turn about an axis has the sign free: compare the matrix
    np.testing.assert_allclose(xyzw[hits], ref[hits], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)), R, atol=1e-12)
    assert (xyzw[:, 3] >= 0).all() and np.allclose(np.linalg.norm(xyzw, axis=1), 1.0)
    m = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m[0] + m[1] + m[2]
    assert (tr <= 0).sum() >= 3 and {int(np.argmax(np.stack(m)[:, i])) for i in np.flatnonzero(tr <= 0)} == {0, 1, 2}
    assert quat_xyzw_from_matrix(R[:6].reshape(2, 3, 3, 3)).shape == (2, 3, 4)
    np.testing.assert_array_equal(quat_xyzw_from_matrix(np.eye(3)), [0.0, 0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- lift test
@pytest.mark.parametrize("contacts", ["mujoco", "newton"])
def test_no_hands_every_world_falls_along_its_own_gravity(box, contacts):
    cfg = replace(CFG, lift=replace(CFG.lift, contacts=contacts))
    lift = LiftTest(box, None, 1, cfg, device="cpu")
    r = lift.run()
    t = CFG.lift.duration
    expected = 0.5 * CFG.lift.gravity * t * t
    disp = r["final_q"][0, :, :3]  # (6, 3): object frame = world frame, start at the origin
    for k, direction in enumerate(TRIAL_DIRECTIONS):
        along = disp[k] @ np.asarray(direction)
        assert abs(along - expected) < 0.05 * expected, (k, disp[k])
        assert np.linalg.norm(disp[k] - along * np.asarray(direction)) < 1e-3 * expected, (k, disp[k])
    assert np.all(r["displacement"] > 0.95 * expected)  # no world frozen (use_mujoco_cpu pitfall)


def test_palm_squeeze_holds_in_all_six_trials(box_result):
    assert box_result.held[0], box_result.displacement[0]
    assert np.all(box_result.displacement[0] < CFG.lift.threshold)
    assert box_result.success[0] and box_result.reason[0] == "ok"
    assert box_result.penetration.total[0] == pytest.approx(0.001, abs=2e-5)  # the 1 mm squeeze, within 1.5 mm


def test_same_hands_5cm_away_fail(box_result):
    assert not box_result.held[1] and not box_result.success[1]
    assert box_result.reason[1] == "no contact"
    # gravity along the palm normals drops the box 5 cm onto the other hand; the others let it fall freely
    assert np.all(box_result.displacement[1] > 0.04)
    assert np.all(box_result.displacement[1, [0, 1, 4, 5]] > 10.0)


def test_deterministic(box, hand_pair, lift_box, box_grasps):
    a = lift_box.run(box_grasps, steps=15)
    b = lift_box.run(box_grasps, steps=15)
    np.testing.assert_array_equal(a["final_q"], b["final_q"])
    assert np.all(a["displacement"][1, [0, 1, 4, 5]] > 0)  # it did move
    # two whole validate() calls, each building its own model: every result the same, bit for bit
    short = replace(CFG, lift=replace(CFG.lift, duration=15 / CFG.lift.control_hz))
    r1, r2 = (validate(box, box_grasps, hand_pair, short, device="cpu") for _ in range(2))
    for k in ("success", "held", "displacement", "rotation", "reason"):
        np.testing.assert_array_equal(getattr(r1, k), getattr(r2, k), err_msg=k)
    np.testing.assert_array_equal(r1.penetration.total, r2.penetration.total)
    np.testing.assert_array_equal(r1.displacement, a["displacement"])  # and the same as the reused model's run


def test_mujoco_warp_host_index_rebinding_changes_no_result(lift_box, box_grasps, monkeypatch):
    """fast_mujoco_warp_host_index (applied by every LiftTest) rebinds MuJoCo-Warp's Python-scope
    upper_trid_index to the Warp function's own Python body: the same index for every geom-type pair,
    and a lift test with the Warp function put back gives the same poses bit for bit."""
    import importlib

    from mujoco_warp._src import math as mjw_math

    from bimanwarp.validate import MJW_HOST_INDEX_MODULES, fast_mujoco_warp_host_index

    mods = [importlib.import_module(n) for n in MJW_HOST_INDEX_MODULES]
    assert all(m.upper_trid_index is mjw_math.upper_trid_index.func for m in mods)  # rebound by the fixture's LiftTest
    assert fast_mujoco_warp_host_index() == 0  # idempotent
    k = len(mods[0].GeomType)
    assert [mods[0].upper_trid_index(k, i, j) for i in range(k) for j in range(k)] == \
        [mjw_math.upper_trid_index(k, i, j) for i in range(k) for j in range(k)]
    fast = lift_box.run(box_grasps, steps=3)
    for m in mods:
        monkeypatch.setattr(m, "upper_trid_index", mjw_math.upper_trid_index)  # the Warp function, as shipped
    slow = lift_box.run(box_grasps, steps=3)
    np.testing.assert_array_equal(fast["final_q"], slow["final_q"])
    assert fast_mujoco_warp_host_index() == len(mods)  # and it rebinds them again


def test_screen_auto_is_off_on_the_cpu(lift_box):
    """The default screen ("auto") runs every trial at the protocol's substeps on the CPU: the model built here has none."""
    assert CFG.lift.screen_substeps == -1
    assert lift_box.lift.screen_substeps == 0 and lift_box.cfg == CFG.on_device(False, 2)


def test_object_mass_is_density_times_volume(box, lift_box):
    m = lift_box.model
    mass = m.body_mass.numpy().reshape(lift_box.n_worlds, -1)[:, lift_box.object_body]
    np.testing.assert_allclose(mass, CFG.lift.density * np.prod(BOX), rtol=1e-6)
    np.testing.assert_allclose(mass, CFG.lift.density * box.volume, rtol=1e-6)
    # the protocol's density override reaches the built model's mass
    other = LiftTest(box, None, 1, replace(CFG, lift=replace(CFG.lift, density=500.0)), device="cpu")
    mass = other.model.body_mass.numpy().reshape(other.n_worlds, -1)[:, other.object_body]
    np.testing.assert_allclose(mass, 500.0 * np.prod(BOX), rtol=1e-6)


def test_model_layout(lift_box, hand_pair):
    m = lift_box.model
    assert m.world_count == 2 * len(TRIAL_DIRECTIONS)
    g = m.gravity.numpy()[: m.world_count].reshape(2, 6, 3)
    np.testing.assert_allclose(g[1], np.asarray(TRIAL_DIRECTIONS) * CFG.lift.gravity)
    per_world = m.shape_count // m.world_count
    assert per_world == 2 * hand_pair.n_geoms + len(lift_box.parts)  # the spec's capsules and boxes only
    ke = m.joint_target_ke.numpy().reshape(m.world_count, -1)[0]
    assert np.count_nonzero(ke == CFG.lift.kp) == 2 * hand_pair.n_joints


# ----------------------------------------------------------------------------- penetration check
def test_penetration_5mm_fails_and_half_mm_clear_passes(box, hand_pair):
    pose = np.concatenate([palms_on_box(hand_pair, -0.005), palms_on_box(hand_pair, 0.0005)])
    pen = penetration_depths(box, hand_pair, pose)
    assert pen.hand_in_object[0] == pytest.approx(0.005, abs=2e-5)
    assert pen.object_in_hand[0] == pytest.approx(0.005, abs=2e-5)
    assert pen.total[0] > CFG.penetration.max_total
    assert pen.total[1] == 0.0 and pen.total[1] <= CFG.penetration.max_total
    assert pen.clearance[1] == pytest.approx(0.0005, abs=2e-5)
    reason = classify(np.array([True, True]), pen, CFG)
    assert list(reason) == ["penetration", "ok"]


def test_skipping_penetrating_grasps_keeps_every_verdict(box, hand_pair):
    """validate(skip_penetrating=True) (the experiments' validations) does not simulate a grasp failing the
    penetration check: the same success and reason for every grasp, the others' motion as without it."""
    pose = np.concatenate([palms_on_box(hand_pair, -0.005), palms_on_box(hand_pair, -0.001), palms_on_box(hand_pair, 0.05)])
    short = replace(CFG, lift=replace(CFG.lift, duration=15 / CFG.lift.control_hz))
    full = validate(box, pose, hand_pair, short, device="cpu")
    fast = validate(box, pose, hand_pair, short, device="cpu", skip_penetrating=True)
    assert list(full.reason) == list(fast.reason) == ["penetration", "ok", "no contact"]
    np.testing.assert_array_equal(full.success, fast.success)
    assert np.isfinite(full.displacement[0]).all() and np.isnan(fast.displacement[0]).all() and not fast.held[0]
    np.testing.assert_allclose(fast.displacement[1:], full.displacement[1:], rtol=1e-5, atol=1e-7)
    assert fast.meta["not_simulated"] == 1 and "not_simulated" not in full.meta


def test_geometric_check_is_the_validators_penetration_and_contact_rule(box, hand_pair):
    """optimize.geometric_check (the "check" oversampling cut): a 1 mm squeeze and 0.5 mm clear pass;
    5 mm deep fails (penetration), 5 cm away fails (no contact), a NaN pose fails without an error."""
    from bimanwarp.optimize import geometric_check

    pose = np.concatenate([palms_on_box(hand_pair, g) for g in (-0.001, 0.0005, -0.005, 0.05, 0.0)])
    pose[4, 0] = np.nan
    assert geometric_check(box, hand_pair, pose).tolist() == [True, True, False, False, False]
    pen = penetration_depths(box, hand_pair, pose[:4])
    reason = classify(np.zeros(4, bool), pen, CFG)  # as if none held: the check's rejects are the validator's geometric reasons
    assert list(reason) == ["slipped", "slipped", "penetration", "no contact"]
    assert pen.passes(CFG.penetration).tolist() == [True, True, False, False]
    # a depth that came out non-finite is a penetration failure, never "ok"
    pen.self[1] = np.nan
    assert pen.penetrating(CFG.penetration).tolist() == [False, True, True, False]
    assert classify(np.array([True, True, True, False]), pen, CFG).tolist() == ["ok", "penetration", "penetration", "no contact"]


def test_inter_hand_and_self_penetration(box, hand_pair):
    # the two palms 5 mm into each other, far from the box (left hand turned about x: palm
    # normal +y, fingers along -z, so that only the palms overlap)
    t = np.array([[[0.3, 0.0, 0.0], [0.3, -2 * PALM_HALF_THICKNESS + 0.005, 0.0]]])
    R = np.array([[np.eye(3), np.diag([1.0, -1.0, -1.0])]])
    q = np.zeros((1, 2, hand_pair.n_joints))
    pose = hand_pair.make_pose(t, R, q)
    pen = penetration_depths(box, hand_pair, pose)
    assert pen.inter_hand[0] == pytest.approx(0.005, abs=1e-4)
    assert pen.hand_object[0] == 0.0 and pen.self[0] == 0.0
    # first and middle finger abducted into each other: self-penetration, nothing else
    q2 = q.copy()
    q2[0, :, hand_pair.spec.joint_index("FFJ3")] = hand_pair.joint_lower[hand_pair.spec.joint_index("FFJ3")]
    q2[0, :, hand_pair.spec.joint_index("MFJ3")] = hand_pair.joint_upper[hand_pair.spec.joint_index("MFJ3")]
    pose2 = hand_pair.make_pose(np.array([[[0.3, 0.3, 0.0], [-0.3, -0.3, 0.0]]]), R, q2)
    pen2 = penetration_depths(box, hand_pair, pose2)
    assert pen2.self[0] > 0.005 and pen2.inter_hand[0] == 0.0 and pen2.hand_object[0] == 0.0


def test_collision_points_cover_the_primitives(hand_pair):
    spec = hand_pair.spec
    body, pos, rad = collision_points(spec)
    from bimanwarp.hand import primitive_sdf_numpy

    assert len(body) == len(rad) == len(pos)
    # every point-with-radius touches the surface of a primitive of its link from inside
    for i in range(len(body)):
        d = [primitive_sdf_numpy(g, pos[i][None])[0] + rad[i] for g in spec.collision if g["body"] == body[i]]
        assert min(abs(x) for x in d) < 1e-9
    assert set(body) == {g["body"] for g in spec.collision}


def test_close_fingers_moves_contact_joints_toward_the_object(box, hand_pair, box_grasps):
    checker = PenetrationChecker(box, hand_pair)
    lift = replace(CFG.lift, close_fingers=0.05)
    tgt = closed_targets(checker, box_grasps[:1].copy(), lift)
    q = box_grasps[0].reshape(2, -1)[:, 9:]
    ffj2 = hand_pair.spec.joint_index("FFJ2")
    mfj2 = hand_pair.spec.joint_index("MFJ2")
    # middle finger lies on the box face: flexing pushes it into the box; the off-box first finger stays
    np.testing.assert_allclose(tgt[0, :, mfj2], q[:, mfj2] + 0.05, atol=1e-6)
    np.testing.assert_allclose(tgt[0, :, ffj2], q[:, ffj2])
    assert np.all(tgt >= hand_pair.joint_lower - 1e-9) and np.all(tgt <= hand_pair.joint_upper + 1e-9)
    off = closed_targets(checker, box_grasps[:1].copy(), CFG.lift)
    np.testing.assert_array_equal(off[0], q)


# ----------------------------------------------------------------------------- objects, results
def test_convex_object_is_its_own_hull_and_concave_one_is_decomposed(box, tmp_path, monkeypatch):
    monkeypatch.setenv("BIMANWARP_CACHE", str(tmp_path))
    parts = convex_decomposition(box)
    assert len(parts) == 1 and len(parts[0][0]) == 8
    a = trimesh.creation.box((0.1, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.1, 0.02))
    b.apply_translation((0.04, 0.04, 0.0))
    u = trimesh.boolean.union([a, b], engine="manifold")
    ell = make_object(u.vertices, u.faces, name="ell")
    p1 = convex_decomposition(ell)
    assert len(p1) >= 2
    assert len(list((tmp_path / "coacd").glob("*.npz"))) == 1
    p2 = convex_decomposition(ell)  # from the cache
    assert len(p2) == len(p1) and all(np.array_equal(x[0], y[0]) for x, y in zip(p1, p2))
    # the same mesh a few ulps off (as after reloading it from a grasp file) gets the same pieces,
    # computed afresh as well as from the cache
    from bimanwarp.objects import ObjectModel

    nudged = ObjectModel(ell.name, ell.vertices + 1e-16 * np.sign(ell.vertices), ell.faces, ell.density, ell.friction,
                         ell.scale, np.zeros(3), [])
    assert not np.array_equal(nudged.vertices, ell.vertices)
    for p3 in (convex_decomposition(nudged), convex_decomposition(nudged, use_cache=False)):
        assert len(p3) == len(p1) and all(np.array_equal(x[0], y[0]) for x, y in zip(p1, p3))


def test_result_summary(box_result):
    s = box_result.summary()
    assert s["grasps"] == 2 and s["success"] == 1 and s["success_rate"] == 0.5
    assert s["failures"] == {"penetration": 0, "no contact": 1, "slipped": 0}
    assert len(s["trial_success_rate"]) == 6
    assert "1/2 grasps valid" in str(box_result)
    arrays = box_result.as_arrays()
    assert arrays["valid_displacement"].shape == (2, 6) and arrays["valid_reason"].tolist() == ["ok", "no contact"]


def test_record_gives_every_body_of_the_recorded_grasp(lift_box, box_grasps, hand_pair):
    r = lift_box.run(box_grasps, steps=2, record=[1])
    tr = r["trajectory"]
    assert tr.shape == (3, 1, 6, 2 * hand_pair.n_bodies + 1, 7)
    assert len(r["body_labels"]) == tr.shape[3] and r["body_labels"][-1] == "object"
    t, _, _ = hand_pair.split_pose(box_grasps[1:2])
    np.testing.assert_allclose(tr[:, 0, :, 0, :3], np.broadcast_to(t[0, 0], (3, 6, 3)), atol=1e-6)  # right palm fixed
    np.testing.assert_allclose(tr[-1, 0, :, -1], r["final_q"][1], atol=0)


# ----------------------------------------------------------------------------- solver capacities
def test_capacity_bits_are_mujoco_warps():
    from mujoco_warp import OverflowType as O

    from bimanwarp.validate import CAPACITY_OVERFLOW, NEWTON_CONTACT_OVERFLOW

    assert CAPACITY_OVERFLOW == int(O.NEFC | O.NJMAX_NNZ | O.BROADPHASE | O.NARROWPHASE | O.CCD)
    assert NEWTON_CONTACT_OVERFLOW == int(O.NARROWPHASE)  # a full Newton pool reads as dropped contacts
    assert not CAPACITY_OVERFLOW & int(O.ITERATIONS | O.LS_ITERATIONS)  # an iteration limit drops nothing
    from bimanwarp.validate import SOLVER_LIMIT

    assert SOLVER_LIMIT == int(O.ITERATIONS | O.LS_ITERATIONS)


def test_iteration_limits_are_counted_not_printed(box, hand_pair, box_grasps, capfd):
    """A solve stopped at LiftProtocol.iterations (here 1) is a solver setting, not a lost contact: no re-run, no
    per-substep print, the trials counted in meta["solver_limit_trials"]."""
    capped = replace(CFG, lift=replace(CFG.lift, iterations=1, duration=2 / CFG.lift.control_hz))
    r = validate(box, box_grasps, hand_pair, capped, device="cpu")
    assert 0 < r.meta["solver_limit_trials"] <= 12 and "capacity_rebuilds" not in r.meta
    assert "iterations limit reached" not in capfd.readouterr().out


def test_overflow_rebuilds_with_doubled_capacity(box, hand_pair, box_grasps, lift_box):
    """Real overflows: the squeeze grasp needs 36 contacts and up to 38 constraint rows per world (with the default's
    2 mm detection gap the far hands' grasp overflows nconmax 8 too)."""
    from bimanwarp.errors import BimanwarpError

    r = lift_box.run(box_grasps, steps=3)
    assert r["overflow"].shape == (2, 6) and not r["overflow"].any()
    short = replace(CFG, lift=replace(CFG.lift, duration=4 / CFG.lift.control_hz))  # 4 control steps
    clean = validate(box, box_grasps, hand_pair, short, device="cpu")
    assert "capacity_rebuilds" not in clean.meta
    small = replace(short, lift=replace(short.lift, nconmax=8, njmax=40))  # contacts and rows dropped
    r = validate(box, box_grasps, hand_pair, small, device="cpu")
    assert (r.meta["capacity_rebuilds"], r.meta["capacity_reruns"], r.meta["nconmax"], r.meta["njmax"]) == (1, 2, 16, 80)
    assert "; 2 grasps re-run with solver buffers grown to nconmax 16 / njmax 80 per world after an overflow;" in str(r)
    assert "grown" not in str(clean)
    np.testing.assert_allclose(r.displacement, clean.displacement, atol=1e-6)  # the rebuilt model's physics
    from bimanwarp.validate import record_grasp  # the recorder runs through the same check

    a, _ = record_grasp(box, box_grasps, 0, short, hands=hand_pair, device="cpu")
    b, _ = record_grasp(box, box_grasps, 0, small, hands=hand_pair, device="cpu")
    np.testing.assert_allclose(b, a, atol=1e-6)
    tiny = replace(short, lift=replace(short.lift, nconmax=1, njmax=4))  # still too small after two doublings
    with pytest.raises(BimanwarpError, match="overflowed .* in 2 of 2 grasps even at nconmax 4 / njmax 16"):
        validate(box, box_grasps, hand_pair, tiny, device="cpu")


def test_overflow_reruns_only_the_grasps_that_overflowed(box, hand_pair, box_grasps):
    """The squeeze grasp (0) overflows nconmax 8 / njmax 40, the far hands (1) do not: only grasp 0 runs again, at
    16 / 80, and both grasps' motion -- recorded trajectories included -- is a clean run's. (Every-substep detection:
    the default's 2 mm gap makes grasp 1 overflow 8 too.)"""
    from bimanwarp.validate import _run_with_capacity

    short = replace(EVERY_SUBSTEP, lift=replace(EVERY_SUBSTEP.lift, duration=3 / CFG.lift.control_hz))
    small = replace(short, lift=replace(short.lift, nconmax=8, njmax=40))
    clean = LiftTest(box, hand_pair, 2, short, device="cpu").run(box_grasps, record=[1, 0])
    lt = LiftTest(box, hand_pair, 2, small, device="cpu")
    r, same, rebuilds = _run_with_capacity(lt, box_grasps, None, record=[1, 0])
    assert same is lt and rebuilds == 1 and r["reruns"] == 1 and r["capacity"] == (16, 80)
    assert not r["overflow"].any()
    np.testing.assert_allclose(r["displacement"], clean["displacement"], atol=1e-6)
    np.testing.assert_allclose(r["trajectory"], clean["trajectory"], atol=1e-6)
    first = lt.run(box_grasps, record=[1, 0])  # the small model's own run: grasp 1 as clean, grasp 0 not
    assert first["overflow"][0].any() and not first["overflow"][1].any()
    np.testing.assert_array_equal(r["trajectory"][:, 0], first["trajectory"][:, 0])
    # all of a chunk overflowed: the bigger model, at the full size, serves the next chunks
    one = LiftTest(box, hand_pair, 1, small, device="cpu")
    r1, kept, _ = _run_with_capacity(one, box_grasps[:1], None)
    assert kept is not one and kept.n_grasps == 1 and (kept.lift.nconmax, kept.lift.njmax) == (16, 80)
    np.testing.assert_allclose(r1["displacement"], clean["displacement"][:1], atol=1e-6)
    # the doublings count from the protocol's capacity: an 8 / 40 model already grown twice from a protocol's 2 / 10
    # (a model kept over chunks) stops at its overflow instead of growing on to 16 / 80
    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError, match="in 1 of 1 grasps even at nconmax 8 / njmax 40"):
        _run_with_capacity(LiftTest(box, hand_pair, 1, small, device="cpu"), box_grasps[:1], None, base_nconmax=2)


# ----------------------------------------------------------------------------- MuJoCo-Warp's contacts, reused between passes


def test_mujoco_contact_refresh_matches_a_fresh_detection(box, hand_pair, box_grasps):
    """Between passes, each MuJoCo-Warp contact is refreshed from witness points that move with their geoms: moved
    by 0.3 mm (the object, the hands fixed), every contact's refreshed distance is a fresh detection's to 1 um."""
    import mujoco_warp as mjw

    lt = LiftTest(box, hand_pair, 1, CFG, device="cpu")
    lt.run(box_grasps[:1], steps=1)
    m, d, reuse = lt.solver.mjw_model, lt.solver.mjw_data, lt._reuse

    def contacts():
        n = int(d.nacon.numpy()[0])
        keys = zip(d.contact.worldid.numpy()[:n], *d.contact.geom.numpy()[:n].T)
        out = {}
        for k, dist in zip(keys, d.contact.dist.numpy()[:n]):
            out.setdefault(tuple(int(x) for x in k), []).append(float(dist))
        return {k: v[0] for k, v in out.items() if len(v) == 1}

    with lt.hessian_tiling():  # a direct MuJoCo-Warp call on the lift test's model (its solve included)
        reuse.detect = True
        mjw.forward(m, d)
        before = contacts()
        q = d.qpos.numpy()
        q[:, -7:-4] += np.array([0.0, 3e-4, 1e-4])  # the object's free joint comes last: its position (object frame = world)
        d.qpos.assign(q)
        reuse.detect = False
        mjw.forward(m, d)
        refreshed = contacts()
        reuse.detect = True
        mjw.forward(m, d)
        fresh = contacts()
    touching = [k for k in before if k in fresh and before[k] < 0 and fresh[k] < 0]
    assert len(touching) >= 12, touching  # both palms on the box in all six worlds
    moved = np.array([refreshed[k] - before[k] for k in touching])
    assert np.abs(moved).max() > 2e-4  # the palms' distances did change
    np.testing.assert_allclose([refreshed[k] for k in touching], [fresh[k] for k in touching], atol=1e-6)


def test_mujoco_contacts_reused_between_passes_keep_the_verdicts(box, hand_pair, box_grasps, lift_box, box_result):
    """The default, contacts="mujoco" with collide_every 0: MuJoCo-Warp's own detection runs once per control step
    (2 mm gap) and its contacts are refreshed on the substeps between. Both hand-built grasps get the verdicts of a
    pass every substep (collide_every 1) in every trial; a model without reuse is untouched by the hook."""
    from bimanwarp.validate import _ContactReuse

    assert isinstance(lift_box._reuse, _ContactReuse) and lift_box.solver._use_mujoco_contacts and lift_box.pipeline is None
    assert np.allclose(lift_box.solver.mjw_model.geom_gap.numpy(), 0.001) and not lift_box.solver.mjw_model.geom_margin.numpy().any()
    every = LiftTest(box, hand_pair, 2, EVERY_SUBSTEP, device="cpu")
    assert every._reuse is None and not hasattr(every.solver.mjw_data, "_bimanwarp_contact_reuse")
    assert not every.solver.mjw_model.geom_gap.numpy().any()
    steps = 4
    b = every.run(box_grasps, steps=steps)
    passes = lift_box._reuse.passes
    lift_box.run(box_grasps, steps=steps)
    assert lift_box._reuse.passes - passes == steps  # one detection per control step, the other substeps refreshed
    np.testing.assert_array_equal(every.run(box_grasps, steps=steps)["final_q"], b["final_q"])  # the hook left it alone
    r = validate(box, box_grasps, hand_pair, EVERY_SUBSTEP, lift_test=every)
    np.testing.assert_array_equal(r.trial_held, box_result.trial_held)
    # the palm boxes' single face contacts creep the squeezed box a few mm in either case (2.4 / 3.6 mm at most), far from 2 cm
    assert box_result.success[0] and np.all(box_result.displacement[0] < 5e-3) and np.all(r.displacement[0] < 5e-3)
    assert (box_result.meta["contacts"], box_result.meta["collide_every"], box_result.meta["contact_gap_m"]) == ("mujoco", CFG.lift.substeps, 0.002)
    assert "contacts" not in r.meta  # every-substep detection, as files before 2026-12-24: not named


def test_state_synced_once_per_control_step_is_the_per_substep_motion(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.state_sync "control" (the default): MuJoCo-Warp's Data carries the state through the substeps and
    Newton's State comes back once per control step. The motion of SolverMuJoCo.step every substep ("substep": the
    state pushed in and pulled back every substep) to float32 round-off, in every trial of both hand-built grasps,
    the far hands' falling box included; Newton's contacts always step per substep."""
    steps = 8
    assert lift_box.native_substeps
    sub = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, state_sync="substep")), device="cpu")
    assert not sub.native_substeps
    a, b = lift_box.run(box_grasps, steps=steps), sub.run(box_grasps, steps=steps)
    np.testing.assert_allclose(a["final_q"], b["final_q"], atol=2e-5)
    np.testing.assert_allclose(a["displacement"], b["displacement"], atol=2e-5)
    assert a["displacement"][1].min() > 0.005  # the far hands' box has fallen (and moved the same in both)
    assert not a["overflow"].any() and not a["solver_limit"].any()
    newton_contacts = LiftTest(box, hand_pair, 1, replace(CFG, lift=replace(CFG.lift, contacts="newton")), device="cpu")
    assert not newton_contacts.native_substeps


def test_hessian_one_tile_keeps_the_motion_and_leaves_mujoco_warp_as_it_was(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.hessian: "auto" on the CPU (the fixture) and "one_tile" factor the 50-dof Hessian as one 52-wide
    tile, "mujoco_warp" blocked in a 64-wide matrix (MuJoCo-Warp's own choice past nv 48). The same motion to float32
    round-off in every trial of both hand-built grasps, and MuJoCo-Warp's one-tile limit is its own again outside each
    test's calls: a blocked model built and run after a one-tile one (and the other way round) runs as built."""
    import mujoco_warp._src.types as mjw_types

    shipped = mjw_types.H_ONE_TILE_MAX
    steps = 8
    blocked = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, hessian="mujoco_warp")), device="cpu")
    one = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, hessian="one_tile")), device="cpu")
    assert mjw_types.H_ONE_TILE_MAX == shipped
    assert (lift_box.solver.mjw_model.nv, lift_box.solver.mjw_model.nv_pad, one.solver.mjw_model.nv_pad, blocked.solver.mjw_model.nv_pad) == (50, 52, 52, 64)
    a, b, c = lift_box.run(box_grasps, steps=steps), blocked.run(box_grasps, steps=steps), one.run(box_grasps, steps=steps)
    assert mjw_types.H_ONE_TILE_MAX == shipped
    np.testing.assert_allclose(a["final_q"], b["final_q"], atol=2e-5)
    np.testing.assert_allclose(a["displacement"], b["displacement"], atol=2e-5)
    np.testing.assert_array_equal(a["final_q"], c["final_q"])  # "auto" on the CPU is "one_tile"
    assert a["displacement"][1].min() > 0.005 and not b["overflow"].any() and not b["solver_limit"].any()


def test_early_convergence_keeps_the_motion_bit_for_bit_and_skips_hessian_rebuilds(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.early_convergence (on by default, the fixture): the Newton solver's convergence test before its
    Hessian rebuild. The same bits as MuJoCo-Warp's own order in every trial of both hand-built grasps, with most
    iterations' rebuilds skipped; off, the hook leaves the model's solve alone (no counter)."""
    steps = 8
    off = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, early_convergence=False)), device="cpu")
    assert off._early is None and lift_box._early is not None
    lift_box._early.skipped.zero_()
    # MuJoCo-Warp's own factor of M (d.qLD) is stale in a step whose Newton solver does not need it: the bound must not
    # read it (here: scaled threefold, which would mark worlds done too early or too late)
    qld = lift_box.solver.mjw_data.qLD
    qld.assign(3.0 * qld.numpy())
    a, b = lift_box.run(box_grasps, steps=steps), off.run(box_grasps, steps=steps)
    np.testing.assert_array_equal(a["final_q"], b["final_q"])
    np.testing.assert_array_equal(a["displacement"], b["displacement"])
    skipped = int(lift_box._early.skipped.numpy()[0])
    world_substeps = lift_box.n_worlds * steps * CFG.lift.substeps
    assert 0.25 * world_substeps < skipped <= world_substeps  # at most one rebuild per world and substep (the last iteration's)
    assert a["displacement"][1].min() > 0.005 and not a["solver_limit"].any()
    # the bound's M^-1 g is against this substep's M (MuJoCo-Warp's step leaves d.qLD at an older configuration's factor):
    # M (m_inv_grad) gives back the gradient, M as the last solve's Hessian rebuild read it
    import warp as wp
    from mujoco_warp._src import support

    ec, d = lift_box._early, lift_box.solver.mjw_data
    back = wp.zeros_like(ec.last_grad)
    with lift_box.hessian_tiling():
        support.mul_m(lift_box.solver.mjw_model, d, back, ec.m_inv_grad)
    g = ec.last_grad.numpy()
    assert np.abs(g).max() > 0  # some world ran an iteration past the first test
    np.testing.assert_allclose(back.numpy(), g, rtol=1e-4, atol=1e-5 * np.abs(g).max())


def _bytes_allocated(fn):
    """Bytes Warp's CPU allocator hands out while ``fn()`` runs, and ``fn``'s result."""
    import warp._src.context as wctx

    total = [0]
    orig = wctx.CpuDefaultAllocator.allocate

    def allocate(self, n):
        total[0] += n
        return orig(self, n)

    wctx.CpuDefaultAllocator.allocate = allocate
    try:
        out = fn()
    finally:
        wctx.CpuDefaultAllocator.allocate = orig
    return total[0], out


def test_kept_scratch_keeps_the_motion_bit_for_bit_and_stops_allocating_every_step(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.kept_scratch (on by default, the fixture): MuJoCo-Warp's collision and solver contexts are built once
    for the test's Data. The same bits as a context allocated at every call, in every trial of both hand-built grasps,
    even with every float of the kept contexts set to NaN first, and one twentieth of the scratch allocated per control
    step. (On CUDA a control step's graph owns whatever is allocated inside it, so this is that graph's memory.)"""
    import dataclasses

    import warp as wp

    steps = 4
    off = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, kept_scratch=False)), device="cpu")
    assert off._kept is None and lift_box._kept is not None
    lift_box.run(box_grasps, steps=1)  # the kept contexts exist from here
    built = lift_box._kept.contexts
    # every float array of the kept contexts filled with NaN: a value MuJoCo-Warp read from an earlier call's scratch
    # would show (a fresh allocation can hand back the bytes just freed, so equal results alone would not tell)
    kept = [lift_box._kept.collision, *lift_box._kept.solver.values()]
    poisoned = 0
    for ctx in kept:
        for f in dataclasses.fields(ctx):
            arr = getattr(ctx, f.name)
            if isinstance(arr, wp.array) and arr.size and arr.numpy().dtype.kind == "f":
                arr.assign(np.full(arr.numpy().shape, np.nan, dtype=arr.numpy().dtype))
                poisoned += 1
    assert poisoned >= 20  # the collision context's EPA / multi-CCD buffers and the solver's vectors and Hessian
    # the same two calls on both: a run, then one at the screen's coarser substeps (the same Data, so the same contexts)
    on_bytes, a = _bytes_allocated(lambda: (lift_box.run(box_grasps, steps=steps), lift_box.run(box_grasps, steps=2, substeps=4)))
    off.run(box_grasps, steps=1)
    off_bytes, b = _bytes_allocated(lambda: (off.run(box_grasps, steps=steps), off.run(box_grasps, steps=2, substeps=4)))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x["final_q"], y["final_q"])
        np.testing.assert_array_equal(x["displacement"], y["displacement"])
    assert built == 2 and lift_box._kept.contexts == 2  # one collision context, one solver context: no new ones
    # the rest is MuJoCo-Warp's small per-call arrays (implicit integration, RNE): about 0.05 MB per world and control step
    # against 1.05 (measured on the demo basin, docs/experiments_gpu/2026-12-24c_h100/)
    assert on_bytes < 0.1 * off_bytes, (on_bytes, off_bytes)
    assert off_bytes > 0.5e6 * lift_box.n_worlds * (steps + 2)


def test_park_unused_keeps_the_used_worlds_bit_for_bit_and_empties_the_rest(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.park_unused (on by default, the fixture): a run that fills only some worlds (the screen's companion, a
    partly filled chunk) raises the hands of the rest away from the object. The used worlds' results are the same bits
    as with plain copies of the last world, and the parked ones end with fewer constraint rows (no contact with the
    object; the copies keep the squeeze's)."""
    steps, used = 3, 4  # the first grasp's six trials less two: worlds 4..11 unused
    mask = np.zeros((2, 6), bool)
    mask.ravel()[:used] = True
    copies = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, park_unused=False)), device="cpu")
    assert lift_box.park_unused and not copies.park_unused
    a, b = lift_box.run(box_grasps, steps=steps, trials=mask), copies.run(box_grasps, steps=steps, trials=mask)
    for k in ("final_q", "displacement", "rotation"):
        np.testing.assert_array_equal(a[k], b[k])
    assert np.isnan(a["displacement"][~mask]).all() and not np.isnan(a["displacement"][mask]).any()
    rows_parked, rows_copies = lift_box.solver.mjw_data.nefc.numpy(), copies.solver.mjw_data.nefc.numpy()
    # left: the hands' joint limits and their own links' contacts; gone: every contact with the object
    assert (rows_parked[used:] < rows_copies[used:]).all(), (rows_parked, rows_copies)
    np.testing.assert_array_equal(rows_parked[:used], rows_copies[:used])
    # no gravity, no force, no hand in reach: a parked world's object has not moved; a copy's has (its trial's gravity)
    obj = np.arange(lift_box.n_worlds) * lift_box.template_bodies + lift_box.object_body
    assert np.abs(lift_box.state_0.body_q.numpy()[obj[used:], :3]).max() < 1e-6
    assert np.abs(copies.state_0.body_q.numpy()[obj[used:], :3]).max() > 1e-5


def test_kept_scratch_stays_off_on_an_unchecked_mujoco_warp(box, hand_pair, monkeypatch):
    """On a MuJoCo-Warp release whose contexts it was not checked against, every call allocates its own (as MuJoCo-Warp does)."""
    import mujoco_warp
    from mujoco_warp._src import collision_driver as cd, solver as mjs

    from bimanwarp.validate import install_kept_scratch_hook

    monkeypatch.setattr(mujoco_warp, "__version__", "9.0.0")
    monkeypatch.setattr(cd, "prepare_collision_context", getattr(cd.prepare_collision_context, "__wrapped__", cd.prepare_collision_context))
    monkeypatch.setattr(mjs, "create_solver_context", getattr(mjs.create_solver_context, "__wrapped__", mjs.create_solver_context))
    assert not install_kept_scratch_hook()
    assert LiftTest(box, hand_pair, 1, CFG, device="cpu")._kept is None
    assert not getattr(mjs.create_solver_context, "_bimanwarp_kept_scratch", False)


def test_early_convergence_stays_off_on_an_unchecked_mujoco_warp(box, hand_pair, monkeypatch):
    """On a MuJoCo-Warp release whose convergence test it was not checked against, the option is off (MuJoCo-Warp's own order)."""
    import mujoco_warp

    monkeypatch.setattr(mujoco_warp, "__version__", "9.0.0")
    assert LiftTest(box, hand_pair, 1, CFG, device="cpu")._early is None


def test_early_convergence_marks_what_mujoco_warp_would_mark_done():
    """kernels.early_convergence.mark_converged on hand-set worlds: done where MuJoCo-Warp's _solve_done would be (a zero
    step, an improvement or a gradient below the tolerance, or the bound 0.5 g^T M^-1 g of the Newton decrement below
    BOUND_MARGIN of it), left to MuJoCo-Warp otherwise; a world already done is not counted again."""
    import warp as wp

    from bimanwarp.kernels.early_convergence import mark_converged
    from bimanwarp.validate import BOUND_MARGIN

    tol, nv = 1e-6, 2
    assert BOUND_MARGIN == 0.5
    #            alpha, improvement, grad,         M^-1 grad,    expected
    worlds = [(0.0, 1.0, (1.0, 1.0), (1.0, 1.0), True),       # the line search did not move
              (0.1, 5e-7, (1.0, 1.0), (1.0, 1.0), True),      # improvement below the tolerance
              (0.1, -5e-7, (1.0, 1.0), (1.0, 1.0), False),    # a negative improvement is not convergence
              (0.1, 1.0, (3e-7, 4e-7), (1.0, 1.0), True),     # |g| = 5e-7
              (0.1, 1.0, (1e-3, 0.0), (0.8e-3, 0.0), True),   # 0.5 g^T M^-1 g = 4e-7 < 0.5 tol
              (0.1, 1.0, (1e-3, 0.0), (1.4e-3, 0.0), False),  # 7e-7: below the tolerance, not below the margin
              (0.1, 1.0, (1e-3, 0.0), (3e-3, 0.0), False),    # 1.5e-6: MuJoCo-Warp's own Newton decrement decides
              (0.1, 1.0, (1.0, 1.0), (1.0, 1.0), False)]      # far from converged
    n = len(worlds) + 1  # the last world is done already
    a = lambda x, dt=float: wp.array(np.asarray(x), dtype=dt, device="cpu")
    grad = np.array([w[2] for w in worlds] + [(0.0, 0.0)])
    done = a([False] * len(worlds) + [True], bool)
    niter, nsolving, skipped = a(np.zeros(n), int), a([n - 1], int), a([0], int)
    wp.launch(mark_converged, dim=n, inputs=[a([tol]), a(np.ones(n)), a(grad), a((grad ** 2).sum(axis=1)),
                                             a([w[3] for w in worlds] + [(0.0, 0.0)]), a([w[1] for w in worlds] + [0.0]),
                                             a([w[0] for w in worlds] + [0.0]), nv, BOUND_MARGIN],
              outputs=[done, niter, nsolving, skipped], device="cpu")
    want = np.array([w[4] for w in worlds])
    np.testing.assert_array_equal(done.numpy()[:-1], want)
    np.testing.assert_array_equal(niter.numpy(), np.r_[want.astype(int), 0])
    assert skipped.numpy()[0] == want.sum() and nsolving.numpy()[0] == n - 1 - want.sum()


def test_deterministic_mode_reaches_mujoco_warp_and_keeps_the_motion(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.deterministic: MuJoCo-Warp's canonical contact / row order and deterministic reductions
    (opt.deterministic ALL); off by default (NONE). The same motion to float32 round-off on the CPU, twice the same bits."""
    import mujoco_warp

    steps = 6
    det = LiftTest(box, hand_pair, 2, replace(CFG, lift=replace(CFG.lift, deterministic=True)), device="cpu")
    flags = mujoco_warp.DeterminismType
    assert int(det.solver.mjw_model.opt.deterministic) == int(flags.ALL) and int(lift_box.solver.mjw_model.opt.deterministic) == int(flags.NONE)
    a, b = det.run(box_grasps, steps=steps), lift_box.run(box_grasps, steps=steps)
    np.testing.assert_allclose(a["final_q"], b["final_q"], atol=2e-5)
    np.testing.assert_array_equal(det.run(box_grasps, steps=steps)["final_q"], a["final_q"])


def test_cpu_workers_give_the_verdicts_and_motion_of_one_process(box, hand_pair, box_grasps):
    """validate(workers=2): the lift test in two spawned CPU processes, a grasp each (their own hands and models); the
    motion and verdicts of one process, every counter there. Refused with a prebuilt lift_test and below 1."""
    from bimanwarp.errors import BimanwarpError

    short = replace(CFG, lift=replace(CFG.lift, duration=10 / 60))  # 10 control steps
    one = validate(box, box_grasps, hand_pair, short)
    two = validate(box, box_grasps, hand_pair, short, workers=2)
    np.testing.assert_allclose(two.displacement, one.displacement, atol=1e-6)
    np.testing.assert_allclose(two.rotation, one.rotation, atol=1e-6)
    np.testing.assert_array_equal(two.success, one.success)
    assert two.meta["workers"] == 2 and "workers" not in one.meta and two.meta["sim_seconds"] > 0
    with pytest.raises(BimanwarpError, match="workers must be >= 1"):
        validate(box, box_grasps, hand_pair, short, workers=0)
    with pytest.raises(BimanwarpError, match="nor a prebuilt lift_test"):
        validate(box, box_grasps, hand_pair, CFG, lift_test=LiftTest(box, hand_pair, 1, CFG, device="cpu"), workers=2)


# ----------------------------------------------------------------------------- packed trials and the screen
def test_packed_trials_run_as_in_their_own_worlds(box, hand_pair, box_grasps, lift_box):
    """run(trials=...) packs any (grasp, trial) pairs into the worlds, each with its own trial's gravity: the same
    motion as in the grasp's own six worlds, in a model of one grasp's size for seven trials of two grasps' too
    few (the worlds past them idle), and the gravity map goes back for a full run."""
    steps = 6
    full = lift_box.run(box_grasps, steps=steps)
    one = LiftTest(box, hand_pair, 1, CFG, device="cpu")
    mask = np.zeros((2, 6), bool)
    mask[0, [1, 4]] = mask[1, [0, 2, 3, 5]] = True  # 6 trials: all of the one-grasp model's worlds
    r = one.run(box_grasps, steps=steps, trials=mask)
    np.testing.assert_allclose(r["final_q"][mask], full["final_q"][mask], atol=1e-6)
    assert np.isnan(r["displacement"][~mask]).all() and not r["overflow"][~mask].any()
    few = np.zeros((2, 6), bool)
    few[1, [1, 4]] = True
    r = one.run(box_grasps, steps=steps, trials=few)
    np.testing.assert_allclose(r["final_q"][few], full["final_q"][few], atol=1e-6)
    np.testing.assert_allclose(one.run(box_grasps[1:], steps=steps)["final_q"], full["final_q"][1:], atol=1e-6)
    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError, match="trials: a"):
        one.run(box_grasps, steps=1, trials=np.ones((2, 6), bool))  # 12 trials, 6 worlds


def test_screen_reruns_only_what_it_flags_and_keeps_the_verdicts(box, hand_pair, box_grasps, box_result):
    """screen_substeps: every trial at 4 substeps first, then those that fail there (or pass half the threshold)
    at the protocol's 16 in the companion model: the squeezed box's six trials are held at 4 and not re-run; the far
    hands' six fail at 4 and are re-run, so their motion is the 16-substep run's; the verdicts are the full run's."""
    cfg = replace(CFG, lift=replace(CFG.lift, screen_substeps=4, screen_capacity=0.5))
    r = validate(box, box_grasps, hand_pair, cfg, device="cpu")
    np.testing.assert_array_equal(r.trial_held, box_result.trial_held)
    np.testing.assert_array_equal(r.success, box_result.success)
    assert r.meta["screen_substeps"] == 4 and r.meta["screen_reruns"] == 6
    assert 0 < r.meta["screen_rerun_seconds"] < r.meta["sim_seconds"]  # the companion's share of the simulation time
    assert str(r).endswith("; screened at 4 substeps, 6 trials re-run") and "screen" not in str(box_result)
    np.testing.assert_allclose(r.displacement[1], box_result.displacement[1], rtol=1e-5)
    assert np.all(r.displacement[0] < 5e-3) and not np.array_equal(r.displacement[0], box_result.displacement[0])
    # a margin of 0.01 re-runs the squeeze's trials too (they creep more than 0.2 mm); one grasp's worlds: two passes
    tight = replace(cfg, lift=replace(cfg.lift, screen_margin=0.01))
    t = validate(box, box_grasps, hand_pair, tight, device="cpu")
    assert t.meta["screen_reruns"] == 12
    np.testing.assert_allclose(t.displacement, box_result.displacement, rtol=1e-5, atol=1e-7)


def test_overlap_companion_keeps_every_result_over_chunks(box, hand_pair, box_grasps, monkeypatch):
    """LiftProtocol.overlap_companion: over two chunks, the first chunk's companion pass (the far hands' six trials at
    16 substeps) waits for the second chunk's first run (on CUDA they run side by side; on the CPU one after the other).
    Every trial's result is the same bits as without it, and the screen re-runs the same 12 trials."""
    grasps = np.concatenate([box_grasps[::-1], box_grasps[::-1]])  # far, squeeze, far, squeeze: two chunks of two
    base = replace(CFG.lift, screen_substeps=4, screen_capacity=0.5, duration=30 / CFG.lift.control_hz, max_worlds=12)
    import bimanwarp.validate as V

    together = []
    run_together = V.run_together
    monkeypatch.setattr(V, "run_together", lambda runs: together.append([lt.n_worlds for lt, _ in runs]) or run_together(runs))
    out = {}
    for overlap in (False, True):
        cfg = replace(CFG, lift=replace(base, overlap_companion=overlap))
        done = []
        out[overlap] = validate(box, grasps, hand_pair, cfg, device="cpu", callback=lambda d, t: done.append((d, t)))
        assert done == [(2, 4), (4, 4)]  # both chunks reported, in order
        assert together == ([[12, 6]] if overlap else [])  # the second chunk's first run beside the first's companion
    a, b = out[True], out[False]
    np.testing.assert_array_equal(a.displacement, b.displacement)
    np.testing.assert_array_equal(a.rotation, b.rotation)
    np.testing.assert_array_equal(a.success, b.success)
    assert a.meta["screen_reruns"] == b.meta["screen_reruns"] == 12
    assert list(a.success) == [False, True, False, True]
    assert 0 < a.meta["screen_rerun_seconds"] < a.meta["sim_seconds"]
    # the CPU runs them one after the other (side by side needs CUDA streams), and says so
    assert a.meta["screen_side_by_side"] == 0 and "screen_side_by_side" not in b.meta


def test_run_paused_mid_way_hands_back_the_motion_so_far_and_goes_on_unchanged(hand_pair, box_grasps, lift_box):
    """LiftTest._run_stages(pause_at=K), the screen's early start: after K control steps it hands back the (B, 6)
    displacements and turns so far -- those of a K-step run, bit for bit -- and then finishes as a run without the pause."""
    from bimanwarp.validate import _last_stage

    with lift_box.hessian_tiling():
        st = lift_box._run_stages(box_grasps, None, 6, None, None, None, None, pause_at=3)
        next(st)
        disp, rot = next(st)
        next(st)
        whole = _last_stage(st)
    three = lift_box.run(box_grasps, steps=3)
    np.testing.assert_array_equal(disp, three["displacement"])
    np.testing.assert_array_equal(rot, three["rotation"])
    np.testing.assert_array_equal(whole["final_q"], lift_box.run(box_grasps, steps=6)["final_q"])
    assert disp[1].min() > 1e-3 > disp[0].max()  # the far hands' box already falls; the squeezed one holds


def test_screen_early_start_reruns_the_most_moved_trials_beside_the_pass(box, hand_pair, box_grasps, monkeypatch):
    """LiftProtocol.screen_early_step: after K control steps of the screen's pass, its most moved trials (as many as the
    companion has worlds) start their full-substep re-run beside the rest of the pass; the trials flagged at the end
    and not among them re-run after. The results are the screen's alone, bit for bit: with one companion pass or two,
    and where every trial started early (the unflagged keep the screen's motion)."""
    import bimanwarp.validate as V

    base = replace(CFG.lift, screen_substeps=4, screen_capacity=0.5, duration=30 / CFG.lift.control_hz)
    together = []
    run_together = V.run_together
    monkeypatch.setattr(V, "run_together", lambda runs: together.append([lt.n_worlds for lt, _ in runs]) or run_together(runs))

    def run(margin=0.5, **early):
        together.clear()
        r = validate(box, box_grasps, hand_pair, replace(CFG, lift=replace(base, screen_margin=margin, **early)), device="cpu")
        return r, list(together)

    def same(a, b, reruns=True):
        for k in ("displacement", "rotation", "success", "trial_held"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        assert not reruns or a.meta["screen_reruns"] == b.meta["screen_reruns"]

    plain, _ = run()
    early, calls = run(screen_early_step=10)
    assert calls == [[12, 6]]  # the pass (two grasps' 12 worlds) beside the companion (one grasp's six)
    same(early, plain)
    assert plain.meta["screen_reruns"] == 6
    # the far hands' six trials started early, all flagged at the end; on the CPU one after the other
    assert (early.meta["screen_early_step"], early.meta["screen_early_reruns"], early.meta["screen_early_flagged"]) == (10, 6, 6)
    assert early.meta["screen_side_by_side"] == 0 and "screen_early_reruns" not in plain.meta
    # a tight margin flags the squeeze's trials too: the far hands' go early, the squeeze's after the pass (a second
    # companion pass), as the screen's own two passes
    tight, _ = run(margin=0.01)
    tight_early, _ = run(margin=0.01, screen_early_step=10)
    same(tight_early, tight)
    assert tight.meta["screen_reruns"] > 6 and tight_early.meta["screen_early_flagged"] == 6
    # a companion of every world: at the default floor (0.5 mm) only the far hands' trials start early (the squeeze has
    # barely moved by step 10); with no floor every trial does, and the squeeze's, unflagged, keep the screen's motion
    floor, _ = run(screen_early_step=10, screen_capacity=1.0)
    everything, _ = run(screen_early_step=10, screen_capacity=1.0, screen_early_move=0.0)
    same(floor, plain)
    same(everything, plain, reruns=False)
    assert floor.meta["screen_early_reruns"] == 6 and (everything.meta["screen_early_reruns"], everything.meta["screen_early_flagged"]) == (12, 6)
    assert everything.meta["screen_reruns"] == 12  # (every trial re-run once, six of them for nothing)


def test_screen_early_start_takes_only_grasps_that_pass_the_penetration_check(box, hand_pair, box_grasps):
    """_screen_early's pick: a grasp that fails the penetration check never starts early (it fails whatever it does),
    and none moved less than screen_early_move does; with nothing to re-run, the pass alone runs on."""
    from bimanwarp.validate import _screen_early

    cfg = replace(CFG, lift=replace(CFG.lift, screen_substeps=4, screen_capacity=0.5, duration=20 / CFG.lift.control_hz,
                                    screen_early_step=10))
    lt = LiftTest(box, hand_pair, 2, cfg, device="cpu")
    first, early, rf = _screen_early(lt, box_grasps, None, np.array([True, False]))  # the far hands "penetrating"
    assert not early.any() and rf is None  # and the squeeze below the 0.5 mm floor at step 10
    assert first["displacement"][1].min() > 0.01  # the pass ran to its end: the far hands' box fell
    first, early, rf = _screen_early(lt, box_grasps, None, np.array([True, True]))
    assert early[1].all() and not early[0].any() and np.isfinite(rf["displacement"][early]).all()


# ----------------------------------------------------------------------------- Newton's collision pipeline
NEWTON_CONTACTS = replace(CFG, lift=replace(CFG.lift, contacts="newton", collide_every=CFG.lift.substeps, contact_gap=0.002))


def test_newton_contacts_reused_over_substeps_hold_the_squeeze_and_drop_the_far_hands(box, hand_pair, box_grasps):
    """contacts="newton", one collision pass per control step (every CFG.lift.substeps substeps): the same verdicts as
    MuJoCo-Warp's own contacts on the two hand-built grasps; the pool's peak is tracked."""
    lt = LiftTest(box, hand_pair, 2, NEWTON_CONTACTS, device="cpu")
    assert lt.pipeline is not None and not lt.solver._use_mujoco_contacts
    r = validate(box, box_grasps, hand_pair, NEWTON_CONTACTS, lift_test=lt)
    assert r.held[0] and r.success[0] and np.all(r.displacement[0] < CFG.lift.threshold), r.displacement[0]
    assert not r.held[1] and r.reason[1] == "no contact" and np.all(r.displacement[1, [0, 1, 4, 5]] > 10.0)
    assert 0 < int(lt._ncontact_peak.numpy()[0]) < CFG.lift.nconmax * lt.n_worlds
    assert (r.meta["contacts"], r.meta["collide_every"]) == ("newton", CFG.lift.substeps) and str(r).endswith(
        f"newton contacts (a collision pass every {CFG.lift.substeps} substeps)")


def test_newton_contact_pool_overflow_rebuilds(box, hand_pair, box_grasps):
    short = replace(NEWTON_CONTACTS, lift=replace(NEWTON_CONTACTS.lift, duration=4 / CFG.lift.control_hz))
    clean = validate(box, box_grasps, hand_pair, short, device="cpu")
    assert "capacity_rebuilds" not in clean.meta
    # Newton's contacts of the squeeze grasp, 2 mm gap: 216 in its six worlds (palm boxes give several per face);
    # a pool of 16 per world (192) overflows, one rebuild doubles it to 32 (384)
    small = replace(short, lift=replace(short.lift, nconmax=16, njmax=320))
    r = validate(box, box_grasps, hand_pair, small, device="cpu")
    assert (r.meta["capacity_rebuilds"], r.meta["nconmax"]) == (1, 32)
    np.testing.assert_allclose(r.displacement, clean.displacement, atol=1e-5)


def test_hull_vertices_reach_mujoco_warps_collision_hull_and_multiccd_its_flags(hand_pair):
    """LiftProtocol.hull_vertices: MuJoCo-Warp's support search walks the hull graph MuJoCo builds with
    Newton's maxhullvert (64 by default): 0 gives it every vertex of a 642-vertex convex piece."""
    from mujoco_warp import DisableBit

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    ball = make_object(sphere.vertices, sphere.faces, name="ball")
    counts = {}
    for hv, mccd in ((64, False), (0, True)):
        lt = LiftTest(ball, hand_pair, 1, replace(CFG, lift=replace(CFG.lift, hull_vertices=hv, multiccd=mccd)), device="cpu")
        mm = lt.solver.mj_model
        did = mm.geom_dataid[mm.ngeom - 1]
        counts[hv] = int(mm.mesh_graph[mm.mesh_graphadr[did]])
        assert bool(int(lt.solver.mjw_model.opt.disableflags) & int(DisableBit.MULTICCD)) != mccd
    assert len(lt.parts[0][0]) == 642 and counts == {64: 64, 0: 642}


def test_contact_timeconst_reaches_every_geom_of_every_world_and_stiffens_the_squeeze(box, hand_pair, box_grasps):
    """LiftProtocol.contact_timeconst: every geom's solref time constant in every world (MuJoCo's 0.02 s by
    default); the 1 mm palm squeeze (fixed hand roots: the depth stays) presses harder at 5 ms than at 20 ms, and holds."""
    base = LiftTest(box, hand_pair, 1, CFG, device="cpu")
    stiff = LiftTest(box, hand_pair, 1, replace(CFG, lift=replace(CFG.lift, contact_timeconst=0.005)), device="cpu")
    assert np.allclose(base.solver.mjw_model.geom_solref.numpy()[..., 0], 0.02)
    sr = stiff.solver.mjw_model.geom_solref.numpy()
    assert sr.shape[0] == stiff.n_worlds and np.allclose(sr[..., 0], 0.005) and np.allclose(sr[..., 1], 1.0)
    force = []
    for lt in (base, stiff):
        r = lt.run(box_grasps[:1], steps=6)
        d = lt.solver.mjw_data
        n = d.nacon.numpy()[0]
        w, row = d.contact.worldid.numpy()[:n], d.contact.efc_address.numpy()[:n, 0]  # elliptic cones: row 0 = normal
        force.append(sum(float(d.efc.force.numpy()[w[i], row[i]]) for i in range(n) if w[i] == 4))
        assert np.all(r["displacement"] < 1e-3)
    assert force[1] > 2 * force[0] > 0, force


def test_noslip_reaches_mujoco_warp_and_stops_the_soft_models_friction_creep(box, hand_pair):
    """LiftProtocol.noslip_iterations: MuJoCo's noslip sweeps in MuJoCo-Warp's model (0, MuJoCo's default, unless
    set). A 0.2 mm palm squeeze holds the box by friction alone in every trial; under the soft friction model it
    creeps about a millimetre in 0.5 s (the largest trial), with 10 noslip sweeps less than a quarter of that."""
    squeeze = palms_on_box(hand_pair, -0.0002)
    creep = {}
    for n in (0, 10):
        lt = LiftTest(box, hand_pair, 1, replace(CFG, lift=replace(CFG.lift, noslip_iterations=n)), device="cpu")
        assert lt.solver.mjw_model.opt.noslip_iterations == n
        creep[n] = float(lt.run(squeeze, steps=30)["displacement"].max())
    assert 0 < creep[10] < 0.25 * creep[0] < 2e-3 / 4, creep


@pytest.mark.parametrize("over, match", [
    (dict(contacts="physx"), "contacts must be one of mujoco, newton"),
    (dict(damping="passive"), "damping must be one of drive, joint"),
    (dict(substeps=0), "substeps must be an integer in"),
    (dict(substeps=4.5), "substeps must be an integer in"),
    (dict(contacts="newton", broad_phase="bvh"), "broad_phase must be one of"),
    (dict(contacts="newton", collide_every=3), "divisor of substeps"),
    (dict(contacts="newton", contact_gap=-0.001), "contact_gap must be in"),
    (dict(contacts="newton", contact_gap=float("nan")), "contact_gap must be in"),
    (dict(collide_every=3), "divisor of substeps"),
    (dict(collide_every=-1), "collide_every must be 0"),
    (dict(hull_vertices=3), "hull_vertices must be 0"),
    (dict(contact_timeconst=0.0), "contact_timeconst must be None or in"),
    (dict(contact_timeconst=float("inf")), "contact_timeconst must be None or in"),
    (dict(noslip_iterations=-1), "noslip_iterations must be an integer"),
    (dict(noslip_iterations=2.5), "noslip_iterations must be an integer"),
    (dict(noslip_iterations=10, integrator="discrete"), "no noslip solver for the discrete integrator"),
    (dict(screen_substeps=16), "screen_substeps must be 0"),
    (dict(screen_substeps=6, collide_every=4), "screen_substeps must be 0"),
    (dict(screen_substeps=8, screen_margin=0.0), "screen_margin must be in"),
    (dict(screen_substeps=8, screen_capacity=1.5), "screen_capacity must be in"),
    (dict(screen_early_step=10), "screen_early_step must be 0"),
    (dict(screen_substeps=8, screen_early_step=120), "screen_early_step must be 0"),
    (dict(screen_substeps=8, screen_early_step=10, overlap_companion=True), "exclude each other"),
    (dict(screen_substeps=8, screen_early_step=10, screen_early_move=-1.0), "screen_early_move must be"),
    (dict(state_sync="never"), "state_sync must be one of"),
    (dict(hessian="dense"), "hessian must be one of"),
])
def test_contact_settings_refused_before_any_model_is_built(box, hand_pair, over, match):
    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError, match=match):
        LiftTest(box, hand_pair, 1, replace(CFG, lift=replace(CFG.lift, **over)), device="cpu")


def test_damping_mode_puts_kd_in_the_drive_or_in_the_joint(box, hand_pair):
    """LiftProtocol.damping: "drive" = MuJoCo position actuators with kv = Kd (P + D clamped together by the joint's
    actuator force range); "joint" = kv 0 and Kd as the hand joints' dof_damping (outside the clamp); the clamp and
    Kp are the same in both."""
    lift = CFG.lift
    models = {m: LiftTest(box, hand_pair, 1, replace(CFG, lift=replace(lift, damping=m)), device="cpu").solver.mjw_model
              for m in ("drive", "joint")}
    for mode, m in models.items():
        assert m.nu == 44
        bias = m.actuator_biasprm.numpy().reshape(-1, m.nu, 10)  # (worlds or 1, nu, 10)
        assert np.allclose(bias[..., 1], -lift.kp) and np.allclose(bias[..., 2], -lift.kd if mode == "drive" else 0.0)
        damping = m.dof_damping.numpy().reshape(-1, m.nv)
        hinge = m.dof_armature.numpy().reshape(-1, m.nv)[0] > 0  # the 44 hand hinges (the object's free joint has no armature)
        assert hinge.sum() == 44 and np.allclose(damping[:, ~hinge], 0.0)
        assert np.allclose(damping[:, hinge], lift.kd if mode == "joint" else 0.0)
        rng = m.jnt_actfrcrange.numpy().reshape(-1, m.njnt, 2)[0]
        assert np.isclose(rng[:, 1], lift.torque_limit).sum() == 44


def test_bench_validate_tool_runs_on_cpu(tmp_path, hand_pair, box):
    """tools/bench_validate.py on Warp CPU: one JSON line, one result per variant, LiftProtocol and
    DecompositionConfig overrides told apart, verdict agreement against the first variant, a failing variant's error."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from bimanwarp.grasps import ENERGY_TERMS, GraspSet

    pose = palms_on_box(hand_pair, -0.001)
    gs = GraspSet.from_object(box, pose, np.tile(np.arange(8), (1, 1)), np.ones(1), {k: np.zeros(1) for k in ENERGY_TERMS}, {})
    f = gs.save_npz(tmp_path / "box.npz")
    tool = Path(__file__).resolve().parents[1] / "tools" / "bench_validate.py"
    out = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--grasps", str(f), "--batch", "1", "--steps", "4",
                          "--variant", "base", "--variant", "substeps=4,DecompositionConfig.threshold=0.1,contacts=newton,hessian=mujoco_warp",
                          "--variant", "mjw.H_ONE_TILE_MAX=52,mjw.block_dim.update_gradient_cholesky=64,screen_substeps=8,validate.skip_penetrating=True",
                          "--variant", "solver=bogus"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["benchmark"] == "bench_validate" and res["convex_parts"] == 1  # a box is its own hull
    a, b, c, d = res["results"]
    # a variant that fails costs only its own line: the error named, the others timed
    assert d["variant"] == {"solver": "bogus"} and "error" in d and "grasps_per_s" not in d
    assert a["variant"] == a["decomposition"] == {} and a["worlds"] == b["worlds"] == 6
    assert b["variant"] == {"substeps": 4, "contacts": "newton", "hessian": "mujoco_warp"} and b["decomposition"] == {"threshold": 0.1}
    # LiftProtocol.hessian: "auto" factors the CPU's 50-dof Hessians as one 52-wide tile, "mujoco_warp" blocked in 64
    assert (a["nv_pad"], b["nv_pad"]) == (52, 64)
    # LiftProtocol.early_convergence (on in both): most Newton iterations end without a Hessian rebuild
    assert 0.25 < a["hessian_rebuilds_skipped_per_world_substep"] <= 1.0
    assert a["world_steps_per_s"] > 0 and 0.0 <= b["agree_trials"] <= 1.0 and "agree_success" not in a
    assert b["trials_held_only_here"] + b["trials_held_only_first"] == round((1.0 - b["agree_trials"]) * 6)
    # the palm squeeze's load per world: MuJoCo-Warp one contact per palm/finger pair, Newton several per face pair
    assert 0 < a["contacts_per_world_end"] < b["contacts_per_world_end"] and a["constraint_rows_per_world_end"] > 0
    # a MuJoCo-Warp constant for one variant: nv 50 in one 52-wide Hessian tile instead of the blocked 64 (the others
    # keep MuJoCo-Warp's own); with the screen, whose companion is prebuilt as the main model is
    assert c["variant"] == {"screen_substeps": 8} and c["nv_pad"] == 52
    assert c["mujoco_warp_constants"] == {"H_ONE_TILE_MAX": 52, "block_dim.update_gradient_cholesky": 64}
    assert c["block_dim"] == {"update_gradient_cholesky": [64, 64]}  # a BlockDim field on the model and its companion
    assert "mujoco_warp_constants" not in a and c["screen_reruns"] == 0 and c["companion_worlds"] == 6 and c["agree_success"] == 1.0
    assert c["screen_rerun_s"] == 0.0  # nothing re-run: no companion time
    assert c["validate_args"] == {"skip_penetrating": True} and c["not_simulated"] == 0  # the squeeze passes the check
    bad = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--grasps", str(f), "--variant", "threshold=0.1"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "DecompositionConfig.threshold" in bad.stderr  # two classes' field: named which
    bad = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--grasps", str(f), "--variant", "mjw.block_dim.bogus=64"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "BlockDim field" in bad.stderr
    bad = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--grasps", str(f), "--variant", "validate.workers=2"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "validate.NAME=True|False" in bad.stderr
    # --chunk: one model of 2 grasps reused for a batch of 3 (two chunks); the world-steps count all 3 grasps' worlds
    out = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--grasps", str(f), "--batch", "3", "--chunk", "2",
                          "--steps", "2"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    (c,) = json.loads(out.stdout.strip().splitlines()[-1])["results"]
    assert (c["batch"], c["chunk"], c["worlds"]) == (3, 2, 12) and c["success_rate"] == a["success_rate"]
    assert c["world_steps_per_s"] == pytest.approx(3 * 6 * 2 * CFG.lift.substeps / c["sim_s"])


def test_grasps_per_model_keeps_a_chunk_to_the_gpu_memory():
    """validate's chunk: at most LiftProtocol.max_worlds / 6 grasps; given a CUDA device's free memory, no more than 80 %
    of it at the H100's measured bytes per world (the screen's companion counted): a 24 GB card runs 8,192 grasps in
    three chunks instead of running out of memory, an H100 keeps the max_worlds chunk."""
    from bimanwarp.validate import CUDA_BYTES_PER_WORLD, grasps_per_model

    cap = CFG.lift.max_worlds // 6
    assert (grasps_per_model(10_000, CFG, "cpu"), grasps_per_model(5, CFG, "cpu"), grasps_per_model(0, CFG, "cpu")) == (cap, 5, 1)
    small = grasps_per_model(8192, CFG, "cpu", free_bytes=24e9)
    assert small == int(0.8 * 24e9 / (CUDA_BYTES_PER_WORLD * 6)) and -(-8192 // small) == 3
    screen = replace(CFG, lift=replace(CFG.lift, screen_substeps=6, screen_capacity=0.09))
    assert grasps_per_model(8192, screen, "cpu", free_bytes=24e9) == int(0.8 * 24e9 / (CUDA_BYTES_PER_WORLD * 6 * 1.09))
    assert grasps_per_model(20_000, CFG, "cpu", free_bytes=78 * 2**30) == cap  # an H100's free memory: max_worlds decides
    assert grasps_per_model(100, CFG, "cpu", free_bytes=0) == 1
