"""Strict validation protocol (Warp CPU, MuJoCo-Warp): squeeze, settle, external force.

The palm-squeezed box grasp is the one of ``conftest.py`` (also used by ``test_validate.py``); its strict-protocol outcome is
printed (``pytest -s``), not asserted: only physically certain facts are tested.
"""

import numpy as np
import pytest

from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION, TRIAL_DIRECTIONS
from bimanwarp.errors import BimanwarpError
from bimanwarp.validate import LiftTest, PenetrationChecker, closed_targets, validate

CFG = STRICT_VALIDATION
FREE = [0, 1, 4, 5]  # -x, +x, -z, +z: along the palms, nothing in the way of the 5 cm-away grasp
NORMAL = [2, 3]  # -y, +y: along the palm normals


@pytest.fixture(scope="module")
def lift_box(box, hand_pair):
    return LiftTest(box, hand_pair, 2, CFG, device="cpu")


@pytest.fixture(scope="module")
def strict_result(box, hand_pair, box_grasps, lift_box):
    r = validate(box, box_grasps, hand_pair, CFG, lift_test=lift_box)
    with np.printoptions(precision=4, suppress=True):
        print("\nstrict protocol, palm-squeezed box (0.078 x 0.06 x 0.22 m, %.3f kg, force %.2f N):"
              % (r.meta["object_mass_kg"], r.meta["force_n"]))
        for b, name in enumerate(("squeeze 1 mm", "5 cm away")):
            print(f"  {name}: success {r.success[b]} held {r.held[b]} reason {r.reason[b]}")
            print(f"    displacement (m) -x +x -y +y -z +z: {r.displacement[b]}")
            print(f"    rotation (deg):                    {np.degrees(r.rotation[b])}")
        print("  summary:", r.summary())
    return r


def test_strict_config_numbers():
    lift = CFG.lift
    assert (lift.friction, lift.gravity, lift.force_per_kg) == (0.6, 0.0, 10.0)
    assert lift.threshold == 0.05 and lift.rotation_threshold == pytest.approx(np.radians(15.0))
    assert lift.steps == 120 and lift.settle_steps == 15 and lift.close_fingers == 0.1
    assert lift.directions == TRIAL_DIRECTIONS
    # the paper protocol's numbers are untouched
    assert (DEFAULT_VALIDATION.lift.friction, DEFAULT_VALIDATION.lift.gravity, DEFAULT_VALIDATION.lift.threshold) == (3.0, 9.8, 0.02)
    assert CFG.penetration == DEFAULT_VALIDATION.penetration


def test_no_hands_external_force_moves_each_world_along_its_own_direction(box):
    lift = LiftTest(box, None, 1, CFG, device="cpu")
    m = lift.model
    assert np.all(m.gravity.numpy()[: m.world_count] == 0.0)
    r = lift.run()
    t = CFG.lift.duration
    expected = 0.5 * CFG.lift.force_per_kg * t * t  # F / m = 10 m/s^2 -> 20 m in 2 s
    # no gravity, no force during the settle phase: nothing moves
    assert r["settle_steps"] == 15 and np.all(r["settle_displacement"] < 1e-6)
    disp = r["final_q"][0, :, :3]  # object frame = world frame, start at the origin
    for k, direction in enumerate(TRIAL_DIRECTIONS):
        along = disp[k] @ np.asarray(direction)
        assert abs(along - expected) < 0.05 * expected, (k, disp[k])
        assert np.linalg.norm(disp[k] - along * np.asarray(direction)) < 1e-3 * expected, (k, disp[k])
    assert np.all(r["rotation"] < 1e-3)  # a force through the centre of mass does not turn it


def test_packed_trials_push_each_world_along_its_own_trials_direction(box):
    """run(trials=...) under the strict protocol: a packed world gets its trial's force (no hands: the object flies
    along it, as in its own world) and the next full run has every world's own direction back."""
    lift = LiftTest(box, None, 1, CFG, device="cpu")
    steps = 20
    full = lift.run(steps=steps, settle_steps=2)
    mask = np.zeros((2, 6), bool)
    mask[0, [5]] = mask[1, [0, 3]] = True
    r = lift.run(np.zeros((2, 0), np.float32), steps=steps, settle_steps=2, trials=mask)
    for b, t in zip(*np.nonzero(mask)):
        np.testing.assert_allclose(r["final_q"][b, t], full["final_q"][0, t], atol=1e-6)
    f = lift._force.numpy().reshape(lift.n_worlds, lift.template_bodies, 6)[:, lift.object_body, :3]
    assert np.allclose(f[:3] / np.linalg.norm(f[0]), np.asarray(TRIAL_DIRECTIONS)[[5, 0, 3]], atol=1e-6)
    np.testing.assert_allclose(lift.run(steps=steps, settle_steps=2)["final_q"], full["final_q"], atol=1e-6)


def test_force_is_per_world_weight_of_the_object(lift_box, box):
    f = lift_box._force.numpy().copy().reshape(lift_box.n_worlds, lift_box.template_bodies, 6)  # CPU: numpy() is a view
    mass = CFG.lift.density * box.volume
    np.testing.assert_allclose(f[:, lift_box.object_body, :3], np.tile(np.asarray(TRIAL_DIRECTIONS), (2, 1)) * 10.0 * mass, rtol=1e-5)
    f[:, lift_box.object_body] = 0.0
    assert not np.any(f)  # nothing on the hands, no torque


def test_squeeze_targets_move_contact_joints_only(box, hand_pair, box_grasps):
    tgt = closed_targets(PenetrationChecker(box, hand_pair), box_grasps.copy(), CFG.lift)
    q = box_grasps.reshape(2, 2, -1)[:, :, 9:]
    step = np.abs(tgt - q)
    assert np.all(step <= CFG.lift.close_fingers + 1e-6)
    assert np.count_nonzero(step[0] > 1e-6) > 0  # the fingers on the box faces squeeze
    assert not np.any(step[1] > 1e-6)  # nothing within 5 mm of the object: no squeeze


def test_hands_5cm_away_fail(strict_result):
    r = strict_result
    assert not r.held[1] and not r.success[1] and r.reason[1] == "no contact"
    # along the palms nothing stops the box: free motion under 10 m/s^2 for 2 s (20 m)
    assert np.all(r.displacement[1, FREE] > 15.0)
    # along the palm normals it crosses the 5 cm gap and is stopped by the other palm
    assert np.all(r.displacement[1, NORMAL] > 0.04)
    assert not np.any(r.trial_held[1, FREE])


def test_turn_limit_decides_the_strict_verdict(strict_result):
    """A trial in which the object moved < 5 cm but turned >= 15 deg is not held (strict); under the
    paper protocol (no turn limit) the same motion is; the strict result applies the same rule."""
    from bimanwarp.validate import trials_held

    lim, thr = CFG.lift.rotation_threshold, CFG.lift.threshold
    disp = np.full((3, 6), 0.01)  # 1 cm in every trial
    rot = np.zeros((3, 6))
    rot[1, 4] = lim * 1.01  # just past 15 deg in one trial
    rot[2, 4] = lim * 0.99  # just within
    held = trials_held(disp, rot, thr, lim)
    assert held.all(1).tolist() == [True, False, True] and held[1].tolist() == [True] * 4 + [False, True]
    assert trials_held(disp, rot, thr).all()  # no turn limit: only the 1 cm counts
    r = strict_result
    np.testing.assert_array_equal(r.held, trials_held(r.displacement, r.rotation, r.threshold, r.rotation_threshold).all(1))
    assert r.rotation_threshold == lim


def test_palm_squeeze_outcome_is_reported(strict_result):
    r = strict_result
    # penetration check unchanged from the paper protocol: the 1 mm squeeze, within 1.5 mm
    assert r.penetration.total[0] == pytest.approx(0.001, abs=2e-5)
    assert r.reason[0] in ("ok", "slipped")
    assert r.held[0] == bool(np.all(r.trial_held[0]))
    assert r.meta["protocol"] == "strict" and r.rotation_threshold == CFG.lift.rotation_threshold
    assert (r.meta["squeeze_rule"], r.meta["target_ramp_s"]) == ("contact", 0.25)
    assert len(r.summary()["trial_success_rate"]) == 6


def test_deterministic(lift_box, box_grasps, box, hand_pair):
    tgt = closed_targets(PenetrationChecker(box, hand_pair), box_grasps.copy(), CFG.lift)
    a = lift_box.run(box_grasps, targets=tgt, steps=10, settle_steps=5)
    b = lift_box.run(box_grasps, targets=tgt, steps=10, settle_steps=5)
    np.testing.assert_array_equal(a["final_q"], b["final_q"])
    np.testing.assert_array_equal(a["settle_displacement"], b["settle_displacement"])
    assert np.all(a["displacement"][1, FREE] > 0)  # the force acted


def test_contact_squeeze_pushes_contacts_along_their_normals(box, hand_pair, box_grasps):
    """The contact rule: the contacts of the squeezing grasp move about squeeze_depth into the box, not sideways;
    the hands 5 cm away have no contact and keep their grasp values."""
    from dataclasses import replace

    from bimanwarp.validate import collision_point_positions

    lift = replace(CFG.lift, squeeze_rule="contact", close_fingers=0.2)
    checker = PenetrationChecker(box, hand_pair)
    tgt = closed_targets(checker, box_grasps.copy(), lift)
    with pytest.raises(BimanwarpError, match="squeeze_rule must be"):
        closed_targets(checker, box_grasps.copy(), replace(lift, squeeze_rule="contacts"))
    q = box_grasps.reshape(2, 2, -1)[:, :, 9:]
    assert np.all(np.abs(tgt - q) <= lift.close_fingers + 1e-9)
    np.testing.assert_array_equal(tgt[1], q[1])
    lo, hi = hand_pair.joint_lower, hand_pair.joint_upper
    assert np.all((tgt >= lo - 1e-9) & (tgt <= hi + 1e-9))
    moved = box_grasps.copy().reshape(2, 2, -1)
    moved[:, :, 9:] = tgt
    x0 = collision_point_positions(checker, box_grasps)[0]
    x1 = collision_point_positions(checker, moved.reshape(2, -1))[0]
    d0, n0, _ = box.signed_distance(x0.reshape(-1, 3))
    r = checker.point_radius.numpy()
    near = (d0.reshape(2, -1) - r) < lift.close_distance
    d1, _, _ = box.signed_distance(x1.reshape(-1, 3))
    dn = (d1 - d0).reshape(2, -1)[near]  # clearance change of the contacts
    assert near.sum() > 10 and -0.008 < dn.mean() < -0.002, (near.sum(), dn.mean())
    step = (x1 - x0).reshape(-1, 3)[near.ravel()]
    along = np.sum(step * n0.reshape(-1, 3)[near.ravel()], axis=1)
    tangential = np.linalg.norm(step - along[:, None] * n0.reshape(-1, 3)[near.ravel()], axis=1)
    assert np.median(tangential) < np.median(np.abs(along))  # mostly along the normal


def test_target_ramp_moves_the_pd_targets_linearly(box, hand_pair, box_grasps):
    """LiftProtocol.target_ramp: the PD targets go from the grasp's joint values to the squeeze targets in
    round(target_ramp * 60) control steps, then stay there."""
    from dataclasses import replace

    from bimanwarp.config import ValidationConfig

    lift = replace(CFG.lift, target_ramp=0.1)  # 6 control steps
    lt = LiftTest(box, hand_pair, 2, ValidationConfig(lift=lift), device="cpu")
    tgt = closed_targets(PenetrationChecker(box, hand_pair), box_grasps.copy(), lift)
    q = box_grasps.reshape(2, 2, -1)[:, :, 9:]
    cols = np.concatenate(lt.hand_joint_coords)

    def targets_now():
        return lt.control.joint_target_q.numpy().reshape(lt.n_worlds, -1)[:, cols].reshape(2, 6, 2, -1)

    for n, frac in ((2, 2 / 6), (6, 1.0), (8, 1.0)):
        lt.run(box_grasps, targets=tgt, steps=0, settle_steps=n)
        now = targets_now()
        np.testing.assert_allclose(now, np.broadcast_to((q + frac * (tgt - q))[:, None], now.shape), atol=1e-6)


def test_state_synced_once_per_control_step_pushes_and_ramps_as_per_substep(box, hand_pair, box_grasps, lift_box):
    """LiftProtocol.state_sync "control" (the default) under the strict protocol: the squeeze targets' ramp and the
    external force reach MuJoCo-Warp once per control step, with the motion of SolverMuJoCo.step every substep
    ("substep") to float32 round-off, settle phase and force phase."""
    from dataclasses import replace

    from bimanwarp.config import ValidationConfig

    lift = replace(CFG.lift, target_ramp=0.05)  # 3 control steps of ramp inside the settle phase
    tgt = closed_targets(PenetrationChecker(box, hand_pair), box_grasps.copy(), lift)
    runs = []
    for sync in ("control", "substep"):
        lt = LiftTest(box, hand_pair, 2, ValidationConfig(lift=replace(lift, state_sync=sync)), device="cpu")
        assert lt.native_substeps == (sync == "control")
        runs.append(lt.run(box_grasps, targets=tgt, steps=4, settle_steps=4))
    a, b = runs
    for k in ("final_q", "displacement", "settle_displacement"):
        np.testing.assert_allclose(a[k], b[k], atol=2e-5)
    assert a["displacement"][1].min() > 1e-3  # the far hands' box pushed off by the force in every trial


def test_contact_squeeze_per_link_moments_equal_the_sum_over_points(box, hand_pair, box_grasps):
    """contact_squeeze_targets sums over contacts through per-link moments; the plain least squares over every
    contact point (its Jacobian by finite differences of the point positions) gives the same step."""
    from dataclasses import replace

    from bimanwarp.validate import collision_point_positions, contact_squeeze_targets

    lift = replace(CFG.lift, squeeze_rule="contact", close_fingers=10.0)  # no clipping of the step
    checker = PenetrationChecker(box, hand_pair)
    pose = box_grasps[:1].copy()
    fast = contact_squeeze_targets(checker, pose, lift)
    J, D, eps = hand_pair.n_joints, hand_pair.hand_dim, 1e-3
    x0 = collision_point_positions(checker, pose)[0]
    d, n, _ = box.signed_distance(x0.reshape(-1, 3))
    P = x0.shape[1]
    near = (d.reshape(2, P) - checker.point_radius.numpy()) < lift.close_distance
    jac = np.zeros((2, P, 3, J))
    for j in range(J):
        a, b = pose.copy().reshape(1, 2, D), pose.copy().reshape(1, 2, D)
        a[:, :, 9 + j] += eps
        b[:, :, 9 + j] -= eps
        jac[..., j] = (collision_point_positions(checker, a.reshape(1, -1))[0] - collision_point_positions(checker, b.reshape(1, -1))[0]) / (2 * eps)
    q = pose.reshape(2, D)[:, 9:].astype(np.float64)
    for h in range(2):
        Jk = jac[h][near[h]].reshape(-1, J)
        rhs = (-lift.squeeze_depth * n.reshape(2, P, 3)[h][near[h]]).reshape(-1)
        dq = np.linalg.solve(Jk.T @ Jk + lift.squeeze_damping * np.eye(J), Jk.T @ rhs)
        np.testing.assert_allclose(fast[0, h], np.clip(q[h] + dq, hand_pair.joint_lower, hand_pair.joint_upper), atol=1e-6)


def test_strict_ab_tool_runs_on_cpu(tmp_path, hand_pair, box, box_grasps):
    """tools/strict_ab.py (the simulator-stack A/B of README "Validation in Newton"): one JSON line with the stack's
    versions, the overrides applied (StrictProtocol's own fields too), a verdict per grasp of the first N, and the first
    grasp's drive tracking after each settle step (mean / largest |q - target| of the 44 hand joints, drives at the limit)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from bimanwarp.grasps import ENERGY_TERMS, GraspSet

    gs = GraspSet.from_object(box, box_grasps, np.tile(np.arange(8), (2, 1)), np.ones(2), {k: np.zeros(2) for k in ENERGY_TERMS}, {})
    f = gs.save_npz(tmp_path / "box.npz")
    tool = Path(__file__).resolve().parents[1] / "tools" / "strict_ab.py"
    out = subprocess.run([sys.executable, str(tool), str(f), "--n", "1", "--device", "cpu", "--track",
                          "--variant", "settle=0.05,duration=0.05,damping=joint"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["protocol"] == "strict" and res["newton"] and res["mujoco_warp"]
    assert res["variant"] == {"settle": 0.05, "duration": 0.05, "damping": "joint"}
    assert res["n"] == 1 and len(res["success"]) == 1 and len(res["max_displacement_mm"]) == 1
    t = res["tracking"]
    assert len(t["mean_abs_err"]) == len(t["max_abs_err"]) == len(t["at_torque_limit"]) == 3  # 0.05 s at 60 Hz
    assert all(0 <= a <= b < 0.5 for a, b in zip(t["mean_abs_err"], t["max_abs_err"]))
    assert res["start"] == 0
    bad = subprocess.run([sys.executable, str(tool), str(f), "--start", "2", "--device", "cpu"], capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "--start must be in [0, 2)" in bad.stderr


def test_screen_early_start_counts_the_settle_steps_and_keeps_the_screens_results(box, hand_pair, box_grasps):
    """LiftProtocol.screen_early_step under the strict protocol: K counts from t = 0, settle steps included (15 here).
    Paused inside the settle phase nothing has moved yet, so nothing starts early; paused four steps into the force
    phase the far hands' six trials do. The results are the screen's alone either way, bit for bit."""
    from dataclasses import replace

    base = replace(CFG.lift, screen_substeps=4, screen_capacity=0.5, duration=20 / CFG.lift.control_hz)
    plain = validate(box, box_grasps, hand_pair, replace(CFG, lift=base), device="cpu")
    assert CFG.lift.settle_steps == 15
    for k, n in ((10, 0), (19, 6)):
        r = validate(box, box_grasps, hand_pair, replace(CFG, lift=replace(base, screen_early_step=k)), device="cpu")
        np.testing.assert_array_equal(r.displacement, plain.displacement)
        np.testing.assert_array_equal(r.rotation, plain.rotation)
        np.testing.assert_array_equal(r.success, plain.success)
        assert r.meta["screen_early_reruns"] == n and r.meta["screen_reruns"] == plain.meta["screen_reruns"] == 6
