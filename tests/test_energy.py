"""Energy terms: finite-difference gradients, numpy references, hand-built cases."""

import numpy as np
import pytest
import trimesh
import warp as wp

from bimanwarp.config import DEFAULT
from bimanwarp.energy import Energy
from bimanwarp.errors import BimanwarpError
from bimanwarp.grasps import ENERGY_TERMS
from bimanwarp.hand import rot6d_from_matrix
from bimanwarp.init import initialize
from bimanwarp.objects import make_object

IDENTITY6 = rot6d_from_matrix(np.eye(3))


@pytest.fixture(scope="module")
def box():
    b = trimesh.creation.box((0.4, 0.4, 0.4))
    return make_object(b.vertices, b.faces, "box")


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    return make_object(s.vertices, s.faces, "sphere")


def pose_pair(hp, t_right, t_left, q_right=None, q_left=None, R_right=np.eye(3), R_left=np.eye(3)):
    q_right = np.zeros(hp.n_joints) if q_right is None else q_right
    q_left = np.zeros(hp.n_joints) if q_left is None else q_left
    t = np.array([[t_right, t_left]], dtype=np.float64)
    R = np.array([[R_right, R_left]])
    q = np.array([[q_right, q_left]])
    return hp.make_pose(t, R, q)


def front_extent(hp):
    """Most negative y (palm side) of the hand's surface points at the zero pose."""
    st = hp.forward(pose_pair(hp, [0, 0, 0], [5, 5, 5]))
    return float(st.surface_points.numpy()[0, 0, :, 1].min())


def fd_check(energy, pose, contacts, term, eps=1e-3, dims=None, rtol=0.05):
    value, grad = energy.value_and_grad(pose, contacts, term=term)
    dims = range(pose.shape[1]) if dims is None else dims
    fd = np.zeros_like(grad)
    for k in dims:
        p1, p2 = pose.copy(), pose.copy()
        p1[:, k] += eps
        p2[:, k] -= eps
        e1 = energy.terms(p1, contacts)[term].astype(np.float64)
        e2 = energy.terms(p2, contacts)[term].astype(np.float64)
        fd[:, k] = (e1 - e2) / (2 * eps)
    sel = list(dims)
    g, f = grad[:, sel], fd[:, sel]
    assert np.abs(f).max() > 1e-3, f"{term}: finite differences are all ~0, the case does not exercise the term"
    err = np.linalg.norm(g - f) / np.linalg.norm(f)
    assert err < rtol, f"{term}: relative gradient error {err:.3g}\n{g}\n{f}"
    return value


# ----------------------------------------------------------------------------- references
def test_fc_and_vew_match_numpy_grasp_matrix(hand_pair, sphere):
    E = Energy(sphere, hand_pair)
    pose, contacts = initialize(sphere, hand_pair, 6, seed=3)
    terms = E.terms(pose, contacts)
    st = hand_pair.forward(pose)
    centre = st.contact_spheres.numpy().astype(np.float64)  # default contact model: capsule spheres
    r_all = hand_pair.contact_radius_np.astype(np.float64)
    for b in range(6):
        p = np.concatenate([centre[b, 0, contacts[b, :4]], centre[b, 1, contacts[b, 4:]]])
        r = r_all[contacts[b]]
        sd, n, _ = sphere.signed_distance(p)
        x = p - r[:, None] * n  # the sphere's point nearest the surface
        c = -n.astype(np.float64)
        G = np.zeros((6, 24))
        for j in range(8):
            G[:3, 3 * j : 3 * j + 3] = np.eye(3)
            xx = x[j]
            G[3:, 3 * j : 3 * j + 3] = [[0, -xx[2], xx[1]], [xx[2], 0, -xx[0]], [-xx[1], xx[0], 0]]
        fc = np.linalg.norm(G @ c.ravel())
        vew = np.linalg.det(G @ G.T) ** -0.5
        assert terms["fc"][b] == pytest.approx(fc, rel=1e-4)
        assert terms["vew"][b] == pytest.approx(vew, rel=1e-3)
        assert terms["dis"][b] == pytest.approx(np.abs(sd - r + DEFAULT.energy.preload).sum(), rel=1e-5)


def test_force_closure_contacts_have_zero_fc(box):
    from bimanwarp.energy import contact_terms_at

    h = 0.2  # the box's faces are at +-0.2
    c = np.array([[h, 0, 0], [-h, 0, 0], [0, h, 0], [0, -h, 0], [0, 0, h], [0, 0, -h], [h, 0.05, 0], [-h, 0.05, 0]])
    out = contact_terms_at(box, c[None], device="cpu")
    assert out["fc"][0] < 1e-4  # forces and torques of the inward normals cancel
    assert out["dis"][0] < 1e-6
    G = np.zeros((6, 24))
    for j, x in enumerate(c):
        G[:3, 3 * j : 3 * j + 3] = np.eye(3)
        G[3:, 3 * j : 3 * j + 3] = [[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]]
    assert out["vew"][0] == pytest.approx(np.linalg.det(G @ G.T) ** -0.5, rel=1e-4)
    # all eight contacts on one face: far from force closure
    one_side = contact_terms_at(box, np.c_[np.full(8, h), np.linspace(-0.1, 0.1, 8), np.linspace(0.1, -0.1, 8) ** 2][None], device="cpu")
    assert one_side["fc"][0] > 1.0


# ----------------------------------------------------------------------------- hand-built cases
def test_objpen_inside_and_outside_a_box(hand_pair, box):
    """Right hand palm-down onto the box's +y face: 5 mm in -> penetration, 5 mm out -> none."""
    E = Energy(box, hand_pair)
    y_front = front_extent(hand_pair)
    face = 0.2
    contacts = np.zeros((1, 8), np.int32)
    inside = pose_pair(hand_pair, [0, face - y_front - 0.005, 0], [0, -3, 0])
    outside = pose_pair(hand_pair, [0, face - y_front + 0.005, 0], [0, -3, 0])
    e_in, e_out = E.terms(inside, contacts), E.terms(outside, contacts)
    assert e_in["objpen"][0] > 1e-3
    assert e_out["objpen"][0] == 0.0
    for t in ("selfpen", "bimpen"):
        assert e_in[t][0] == 0.0 and e_out[t][0] == 0.0


def test_sphere_contacts_and_preload_on_a_box_face(hand_pair, box):
    """Palm-down over the +y face: a capsule contact's gap is SDF(axis point) - radius (not the
    candidate point's distance), and ``preload`` shifts E_dis's target and E_objpen's zero."""
    from dataclasses import replace

    y_front = front_extent(hand_pair)
    face = 0.2
    cand = np.flatnonzero(hand_pair.contact_radius_np > 0)[:4]  # four capsule candidates
    contacts = np.tile(cand, 2)[None].astype(np.int32)
    pose = pose_pair(hand_pair, [0, face - y_front + 0.002, 0], [0, -3, 0])
    st = hand_pair.forward(pose, points=("contact_spheres", "contact_candidates"))
    centre = st.contact_spheres.numpy()[0, 0, cand]
    point = st.contact_candidates.numpy()[0, 0, cand]
    r = hand_pair.contact_radius_np[cand]
    assert np.all(np.abs(centre[:, [0, 2]]) < 0.15)  # above the face: SDF = y - 0.2
    gap = centre[:, 1] - r - face
    E = {m: Energy(box, hand_pair, replace(DEFAULT.energy, contact_model=m, preload=0.0), hand_mode="right") for m in ("sphere", "point")}
    assert E["sphere"].terms(pose, contacts)["dis"][0] == pytest.approx(np.abs(gap).sum(), abs=2e-6)
    assert E["point"].terms(pose, contacts)["dis"][0] == pytest.approx(np.abs(point[:, 1] - face).sum(), abs=2e-6)
    pre = Energy(box, hand_pair, replace(DEFAULT.energy, preload=0.0005), hand_mode="right")
    assert pre.terms(pose, contacts)["dis"][0] == pytest.approx(np.abs(gap + 0.0005).sum(), abs=2e-6)
    # E_objpen: 0.3 mm into the face counts without preload, not with 0.5 mm of it; 2 mm in counts less
    st0 = hand_pair.forward(pose_pair(hand_pair, [0, 0, 0], [0, -3, 0]), points=("collision_points",))
    deepest = (st0.collision_points.numpy()[0, 0, :, 1] - hand_pair.collision_radius.numpy()).min()  # the primitives' lowest y
    for depth, zero_with_preload in ((0.0003, True), (0.002, False)):
        p = pose_pair(hand_pair, [0, face - deepest - depth, 0], [0, -3, 0])
        plain, loaded = E["sphere"].terms(p, contacts)["objpen"][0], pre.terms(p, contacts)["objpen"][0]
        assert plain > 0
        assert (loaded == 0) if zero_with_preload else (0 < loaded < plain)


def test_thin_edge_cannot_slip_between_hand_points(hand_pair):
    """A 2 mm plate pushed into the palm box is caught by object points inside the hand."""
    plate = trimesh.creation.box((0.002, 0.3, 0.3))
    obj = make_object(plate.vertices, plate.faces, "plate")
    E = Energy(obj, hand_pair, seed=0)
    # palm box C_palm0 centre is at (0.011, 0, 0.038) in the palm frame: put the plate through it
    pose = pose_pair(hand_pair, [-0.011, -0.2, -0.038], [0, 3, 0])
    pose[0, 1] = 0.0  # palm centre on the plate's mid-plane, the plate cuts through the palm box
    e = E.terms(pose, np.zeros((1, 8), np.int32))
    assert e["objpen"][0] > 1e-3


@pytest.mark.parametrize("preload", [0.0, 0.0005])
def test_objpen_matches_numpy_both_ways_with_preload(hand_pair, preload):
    """E_objpen of a plate cut into the palm = numpy depths of (a) the hand's collision spheres
    inside the plate and (b) the plate's points inside every hand primitive, each beyond preload."""
    from dataclasses import replace

    from bimanwarp.hand import primitive_sdf_numpy, quat_to_matrix

    plate = trimesh.creation.box((0.002, 0.3, 0.3))
    obj = make_object(plate.vertices, plate.faces, "plate")
    E = Energy(obj, hand_pair, replace(DEFAULT.energy, preload=preload), seed=0, hand_mode="right")
    pose = pose_pair(hand_pair, [-0.011, -0.2, -0.038], [0, -3, 0])
    pose[0, 1] = 0.0
    got = E.terms(pose, np.zeros((1, 8), np.int32))["objpen"][0]
    st = hand_pair.forward(pose)
    cp = st.collision_points.numpy()[0, 0].astype(np.float64)
    r = hand_pair.collision_radius.numpy().astype(np.float64) - preload
    d, _, _ = obj.signed_distance(cp)
    want = np.maximum(r - d, 0).sum()  # (a)
    tf = st.body_tf.numpy()[0, 0].astype(np.float64)
    pts = E.object_points.numpy().astype(np.float64)
    inside_any = 0
    for g in hand_pair.hands[0].spec.collision:
        t, q = tf[g["body"], :3], tf[g["body"], 3:]
        R = quat_to_matrix(np.r_[q[3], q[:3]])
        depth = np.maximum(-primitive_sdf_numpy(g, (pts - t) @ R) - preload, 0)  # (b)
        want += depth.sum()
        inside_any += int((depth > 0).sum())
    assert inside_any > 20  # object points really are inside the hand (part b is exercised)
    assert got == pytest.approx(want, rel=2e-3)


def test_bimanual_penetration_both_ways(hand_pair, box):
    E = Energy(box, hand_pair)
    far = pose_pair(hand_pair, [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0])
    overlap = pose_pair(hand_pair, [1.0, 1.0, 1.0], [1.02, 1.0, 1.0])
    c = np.zeros((1, 8), np.int32)
    assert E.terms(far, c)["bimpen"][0] == 0.0
    assert E.terms(overlap, c)["bimpen"][0] > 1e-2
    # swapping the roles of the hands gives the same kind of penetration
    swapped = pose_pair(hand_pair, [1.02, 1.0, 1.0], [1.0, 1.0, 1.0])
    assert E.terms(swapped, c)["bimpen"][0] > 1e-2


def test_relaxed_pose_has_no_self_penetration_and_limits_are_counted(hand_pair, box):
    E = Energy(box, hand_pair)
    spec = hand_pair.spec
    p = pose_pair(hand_pair, [1, 1, 1], [-1, -1, -1], spec.relaxed_pose, spec.relaxed_pose)
    c = np.zeros((1, 8), np.int32)
    assert E.terms(p, c)["selfpen"][0] == 0.0
    q = spec.joint_upper + 0.1
    p2 = pose_pair(hand_pair, [1, 1, 1], [-1, -1, -1], q, spec.relaxed_pose)
    assert E.terms(p2, c)["joint"][0] == pytest.approx(0.1 * spec.n_joints, rel=1e-4)


# ----------------------------------------------------------------------------- gradients
def test_gradients_contact_terms(hand_pair, sphere):
    E = Energy(sphere, hand_pair)
    pose, contacts = initialize(sphere, hand_pair, 2, seed=1)
    # small steps: the normals of a faceted sphere change from face to face (kinks)
    for term in ("dis", "fc", "vew"):
        fd_check(E, pose, contacts, term, eps=1e-4)


def test_gradient_objpen(hand_pair, box):
    E = Energy(box, hand_pair)
    y_front = front_extent(hand_pair)
    q = hand_pair.spec.relaxed_pose
    pose = pose_pair(hand_pair, [0.01, 0.2 - y_front - 0.008, 0.02], [0, -3, 0], q_right=q)
    fd_check(E, pose, np.zeros((1, 8), np.int32), "objpen", dims=list(range(0, 31)), eps=5e-4)


def test_gradient_selfpen(hand_pair, box):
    E = Energy(box, hand_pair)
    rng = np.random.default_rng(0)
    c = np.zeros((1, 8), np.int32)
    for _ in range(200):  # find a joint configuration that overlaps itself
        q = rng.uniform(hand_pair.joint_lower, hand_pair.joint_upper)
        pose = pose_pair(hand_pair, [1, 1, 1], [-1, -1, -1], q_right=q)
        if E.terms(pose, c)["selfpen"][0] > 2e-3:
            break
    else:
        pytest.fail("no self-penetrating configuration found")
    fd_check(E, pose, c, "selfpen", dims=list(range(9, 31)), eps=5e-4)


def test_gradient_bimpen_and_joint(hand_pair, box):
    E = Energy(box, hand_pair)
    c = np.zeros((1, 8), np.int32)
    pose = pose_pair(hand_pair, [1.0, 1.0, 1.0], [1.025, 1.004, 1.01], hand_pair.spec.relaxed_pose, hand_pair.spec.relaxed_pose)
    fd_check(E, pose, c, "bimpen", dims=list(range(0, 9)) + list(range(31, 40)), eps=5e-4)
    q = hand_pair.spec.relaxed_pose + 0.3
    pose_j = pose_pair(hand_pair, [1, 1, 1], [-1, -1, -1], q, q)
    fd_check(E, pose_j, c, "joint", dims=list(range(9, 31)))


def test_total_gradient(hand_pair, sphere):
    E = Energy(sphere, hand_pair)
    pose, contacts = initialize(sphere, hand_pair, 2, seed=4)
    value, grad = E.value_and_grad(pose, contacts)
    terms = E.terms(pose, contacts)
    w = dict(zip(ENERGY_TERMS, E.cfg.weights.as_tuple()))
    np.testing.assert_allclose(value, sum(w[t] * terms[t] for t in ENERGY_TERMS), rtol=1e-5)
    g_sum = sum(w[t] * E.value_and_grad(pose, contacts, term=t)[1] for t in ENERGY_TERMS)
    np.testing.assert_allclose(grad, g_sum, rtol=1e-4, atol=1e-4)


def test_bad_contacts(hand_pair, sphere):
    E = Energy(sphere, hand_pair)
    pose, contacts = initialize(sphere, hand_pair, 2, seed=0)
    with pytest.raises(BimanwarpError, match="contact indices"):
        E.terms(pose, contacts + 1000)
    with pytest.raises(BimanwarpError, match="contacts must be"):
        E.terms(pose, contacts[:1])
    wp.synchronize()


@pytest.mark.parametrize("offset", [[1.02, 1.0, 1.0], [1.0, 1.03, 1.01]])
def test_bimpen_matches_numpy_both_ways(hand_pair, box, offset):
    """E_bimpen of two overlapping hands = numpy depths of each hand's collision spheres inside
    every primitive of the other hand: the culling pass (hand and primitive bounding spheres,
    bit masks) drops no penetrating pair."""
    from bimanwarp.hand import primitive_sdf_numpy, quat_to_matrix

    E = Energy(box, hand_pair)
    q = np.random.default_rng(3).uniform(0, 0.4, size=hand_pair.n_joints)
    pose = pose_pair(hand_pair, [1.0, 1.0, 1.0], offset, q_right=q, q_left=q[::-1].copy())
    got = E.terms(pose, np.zeros((1, 8), np.int32))["bimpen"][0]
    st = hand_pair.forward(pose)
    cp = st.collision_points.numpy()[0].astype(np.float64)
    r = hand_pair.collision_radius.numpy().astype(np.float64)
    want, pairs = 0.0, 0
    for h in (0, 1):
        o = 1 - h
        tf = st.body_tf.numpy()[0, o].astype(np.float64)
        for g in hand_pair.hands[o].spec.collision:
            t, qt = tf[g["body"], :3], tf[g["body"], 3:]
            R = quat_to_matrix(np.r_[qt[3], qt[:3]])
            depth = np.maximum(r - primitive_sdf_numpy(g, (cp[h] - t) @ R), 0)
            want += depth.sum()
            pairs += int((depth > 0).sum())
    assert pairs > 20  # many sphere-primitive pairs overlap
    assert got == pytest.approx(want, rel=2e-3)
