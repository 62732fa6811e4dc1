import os

import numpy as np
import pytest
import warp as wp

os.environ.setdefault("MPLBACKEND", "Agg")
from bimanwarp.device import quiet_warp  # noqa: E402

quiet_warp()
wp.init()


@pytest.fixture(scope="session")
def hand_pair():
    from bimanwarp.hand import HandPair

    return HandPair(device="cpu")


# ------------------------------------------------- the palm-squeezed box (validation tests)
PALM_HALF_THICKNESS = 0.0111  # C_palm0 / C_palm1 half extent along the palm normal (hand y)
BOX = (0.078, 0.06, 0.22)  # x (across the fingers), y (between the palms), z (along the fingers)


def palms_on_box(hands, gap: float) -> np.ndarray:
    """Both palms facing each other on the box's +-y faces, flat hands with the fingers closed
    (together, straight along +z), thumbs beside the box. ``gap`` < 0 presses the palms
    |gap| into the faces (a squeeze), ``gap`` > 0 leaves them that far away."""
    y = BOX[1] / 2 + PALM_HALF_THICKNESS + gap
    # the box covers the palm from the little finger side up to x = 0.018 of the hand frame (the
    # thumb base, at x >= 0.021, stays clear) and the fingers up to the fingertips
    t = np.array([[[0.021, y, -0.09], [0.021, -y, -0.09]]])
    R = np.array([[np.eye(3), np.diag([-1.0, -1.0, 1.0])]])  # left hand turned about z: its palm normal -y -> +y
    return hands.make_pose(t, R, np.zeros((1, 2, hands.n_joints)))


@pytest.fixture(scope="session")
def box():
    """The 0.078 x 0.06 x 0.22 m box that ``palms_on_box`` grasps."""
    import trimesh

    from bimanwarp.objects import make_object

    m = trimesh.creation.box(BOX)
    return make_object(m.vertices, m.faces, name="box")


@pytest.fixture(scope="session")
def box_grasps(hand_pair):
    """Grasp 0: palms squeezing the box by 1 mm; grasp 1: the same hands 5 cm away."""
    return np.concatenate([palms_on_box(hand_pair, -0.001), palms_on_box(hand_pair, 0.05)])


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


# ------------------------------------------------- short lift tests for CLI plumbing tests
SHORT_LIFT_STEPS = 4  # control steps (of the protocol's 120): enough to run every part of the lift test once


@pytest.fixture
def short_lift(monkeypatch):
    """The CLI's validations (``_validation_config`` reads both protocol constants at call time)
    simulate ``SHORT_LIFT_STEPS`` control steps instead of 2 s, the strict settle as many: for tests
    of flags, summaries and written results, whose physics the validation tests check at full length.
    Every other protocol setting is the CLI's own."""
    from dataclasses import replace

    import bimanwarp.config as C

    dt = SHORT_LIFT_STEPS / C.DEFAULT_VALIDATION.lift.control_hz
    monkeypatch.setattr(C, "DEFAULT_VALIDATION", replace(C.DEFAULT_VALIDATION, lift=replace(C.DEFAULT_VALIDATION.lift, duration=dt)))
    strict = C.STRICT_VALIDATION.lift
    monkeypatch.setattr(C, "STRICT_VALIDATION", replace(C.STRICT_VALIDATION, lift=replace(strict, duration=dt, settle=dt, target_ramp=dt)))
    return SHORT_LIFT_STEPS
