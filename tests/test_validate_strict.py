"""Strict validation protocol (Warp CPU, MuJoCo-Warp): squeeze, settle, external force.

The palm-squeezed box grasp is the one of ``conftest.py`` (also used by ``test_validate.py``); its strict-protocol outcome is
printed (``pytest -s``), not asserted: only physically certain facts are tested.
"""

import numpy as np
import pytest

from bimanwarp.config import DEFAULT_VALIDATION, STRICT_VALIDATION, TRIAL_DIRECTIONS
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


def test_palm_squeeze_outcome_is_reported(strict_result):
    r = strict_result
    # penetration check unchanged from the paper protocol: the 1 mm squeeze, within 1.5 mm
    assert r.penetration.total[0] == pytest.approx(0.001, abs=2e-5)
    assert r.reason[0] in ("ok", "slipped")
    assert r.held[0] == bool(np.all(r.trial_held[0]))
    assert r.meta["protocol"] == "strict" and r.rotation_threshold == CFG.lift.rotation_threshold
    assert len(r.summary()["trial_success_rate"]) == 6


def test_deterministic(lift_box, box_grasps, box, hand_pair):
    tgt = closed_targets(PenetrationChecker(box, hand_pair), box_grasps.copy(), CFG.lift)
    a = lift_box.run(box_grasps, targets=tgt, steps=10, settle_steps=5)
    b = lift_box.run(box_grasps, targets=tgt, steps=10, settle_steps=5)
    np.testing.assert_array_equal(a["final_q"], b["final_q"])
    np.testing.assert_array_equal(a["settle_displacement"], b["settle_displacement"])
    assert np.all(a["displacement"][1, FREE] > 0)  # the force acted
