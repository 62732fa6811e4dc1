"""Hand model: FK against MuJoCo C, mirror symmetry, points on the collision geometry, gradients."""

import mujoco
import numpy as np
import pytest
import warp as wp

from bimanwarp.assets import MIRROR, assets_dir, load_hand_spec
from bimanwarp.hand import HandPair, matrix_from_rot6d, random_rotations, rot6d_from_matrix

UPSTREAM = assets_dir() / "shadow_hand" / "upstream" / "wrapper.xml"


def quat_mat(q):
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=np.float64))
    return R.reshape(3, 3)


def tf_to_Rt(tf):
    """Warp transforms (..., 7: p, qx qy qz qw) -> R (..., 3, 3), t (..., 3)."""
    tf = np.asarray(tf, dtype=np.float64)
    q = tf[..., [6, 3, 4, 5]]
    R = np.stack([quat_mat(x) for x in q.reshape(-1, 4)]).reshape(tf.shape[:-1] + (3, 3))
    return R, tf[..., :3]


def mujoco_palm_frame_links(qpos_fingers):
    """Link positions/rotations relative to the palm from the *upstream* MJCF (wrist at 0)."""
    m = mujoco.MjModel.from_xml_path(str(UPSTREAM))
    d = mujoco.MjData(m)
    spec = load_hand_spec()
    out_p, out_R = [], []
    for q in qpos_fingers:
        d.qpos[:] = 0
        for i, name in enumerate(spec.joint_names):
            d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "robot0:" + name)]] = q[i]
        mujoco.mj_kinematics(m, d)
        pid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0:palm")
        Rp, tp = d.xmat[pid].reshape(3, 3), d.xpos[pid]
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0:" + n) for n in spec.body_names]
        out_p.append((d.xpos[ids] - tp) @ Rp)
        out_R.append(np.einsum("ji,njk->nik", Rp, d.xmat[ids].reshape(-1, 3, 3)))
    return np.array(out_p), np.array(out_R)


def test_joint_order_and_limits_come_from_the_model():
    spec = load_hand_spec()
    m = mujoco.MjModel.from_xml_path(str(UPSTREAM))
    assert spec.n_joints == 22 and spec.n_bodies == 23
    for i, name in enumerate(spec.joint_names):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "robot0:" + name)
        assert j >= 0, name
        np.testing.assert_allclose([spec.joint_lower[i], spec.joint_upper[i]], m.jnt_range[j])
    assert np.all(spec.relaxed_pose >= spec.joint_lower) and np.all(spec.relaxed_pose <= spec.joint_upper)


def test_fk_matches_mujoco_both_hands(hand_pair, rng):
    B = 16
    pose = hand_pair.random_pose(B, seed=7)
    t, R, q = hand_pair.split_pose(pose)
    st = hand_pair.forward(pose)
    Rw, tw = tf_to_Rt(st.body_tf.numpy())
    for h, M in ((0, np.eye(3)), (1, MIRROR)):
        p_ref, R_ref = mujoco_palm_frame_links(q[:, h])
        # left hand: reflected positions, rotations conjugated by the reflection
        p_ref = p_ref @ M
        R_ref = M @ R_ref @ M
        # apply the root pose of hand h
        p_world = np.einsum("bij,bnj->bni", R[:, h], p_ref) + t[:, h, None, :]
        R_world = np.einsum("bij,bnjk->bnik", R[:, h], R_ref)
        np.testing.assert_allclose(tw[:, h], p_world, atol=1e-5)
        np.testing.assert_allclose(Rw[:, h], R_world, atol=1e-5)


def test_left_points_are_reflected_right_points(hand_pair):
    B = 8
    pose = hand_pair.random_pose(B, seed=3).reshape(B, 2, -1)
    pose[:, 1, 9:] = pose[:, 0, 9:]  # same joint values
    pose[:, :, :9] = np.r_[0, 0, 0, 1, 0, 0, 0, 1, 0]  # both roots at identity
    st = hand_pair.forward(pose.reshape(B, -1))
    for name in HandPair.POINT_SETS:
        p = getattr(st, name).numpy()
        np.testing.assert_allclose(p[:, 1], p[:, 0] @ MIRROR, atol=1e-6)
    assert np.abs(st.surface_points.numpy()[:, 0, :, 0]).max() > 0.03  # not trivially symmetric


def geom_world_sdf(g, R_body, t_body, p):
    """Signed distance of world points p to collision geom g on a link with world frame (R, t)."""
    Rg = R_body @ quat_mat(g["quat"])
    x = (p - (R_body @ np.asarray(g["pos"]) + t_body)) @ Rg
    s = g["size"]
    if g["type"] == "capsule":
        z = np.clip(x[:, 2], -s[1], s[1])
        return np.linalg.norm(x - np.stack([0 * z, 0 * z, z], 1), axis=1) - s[0]
    qd = np.abs(x) - np.asarray(s)
    return np.linalg.norm(np.maximum(qd, 0), axis=1) + np.minimum(qd.max(1), 0)


@pytest.mark.parametrize("name", HandPair.POINT_SETS)
def test_points_lie_on_collision_geometry(hand_pair, name):
    B = 4
    pose = hand_pair.random_pose(B, seed=11)
    st = hand_pair.forward(pose)
    Rw, tw = tf_to_Rt(st.body_tf.numpy())
    pts = getattr(st, name).numpy()
    body = hand_pair.point_body[name].numpy()
    for h, hand in enumerate(hand_pair.hands):
        for b in range(B):
            d = np.full(len(body), np.inf)
            for g in hand.spec.collision:
                on = body == g["body"]
                if on.any():
                    d[on] = np.minimum(d[on], geom_world_sdf(g, Rw[b, h, g["body"]], tw[b, h, g["body"]], pts[b, h, on]))
            if name == "keypoints":
                assert np.all(d < 0), "keypoint centres must be inside their link's geometry"
            elif name == "collision_points":  # spheres inside the primitive, touching its surface
                r = hand_pair.collision_radius.numpy()
                assert np.all(np.abs(d + r) < 1e-6), np.abs(d + r).max()
            elif name == "contact_spheres":  # capsule axis points with the radius; box points stay (r = 0)
                r = hand_pair.contact_radius_np
                assert np.all(np.abs(d + r) < 5e-4), np.abs(d + r).max()
                assert (r > 0).sum() >= 100 and np.all(r[r > 0] >= 0.005)
                cand = st.contact_candidates.numpy()[b, h]  # each sphere touches its candidate
                assert np.allclose(np.linalg.norm(cand - pts[b, h], axis=1), r, atol=5e-4)
            else:
                assert np.all(np.abs(d) < 5e-4), np.abs(d).max()


def test_point_counts():
    spec = load_hand_spec()
    assert 130 <= len(spec.contact_candidates) <= 160
    assert len(spec.keypoints) == 19
    assert 200 <= len(spec.surface_points) <= 1000
    # contact candidates cover the palm and all five digits
    names = {spec.body_names[b] for b in spec.contact_candidates.body}
    assert {"palm", "ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal"} <= names


def test_points_without_gradient_equal_the_differentiable_layout(hand_pair):
    """forward() without requires_grad runs one thread per point, with it one thread per link:
    the same arithmetic, so the same bits."""
    import warp as wp

    pose = hand_pair.random_pose(5, seed=3)
    plain = hand_pair.forward(pose)
    graded = hand_pair.forward(wp.array(pose, dtype=float, device=hand_pair.device, requires_grad=True))
    assert not plain.body_tf.requires_grad and graded.body_tf.requires_grad
    for name in hand_pair.POINT_SETS:
        np.testing.assert_array_equal(getattr(plain, name).numpy(), getattr(graded, name).numpy(), err_msg=name)


def test_rot6d_roundtrip(rng):
    R = random_rotations(32, rng)
    np.testing.assert_allclose(matrix_from_rot6d(rot6d_from_matrix(R)), R, atol=1e-12)


def test_fk_gradients_match_finite_differences(hand_pair):
    """d(w . points)/d(pose) from wp.Tape vs central differences (float64 reference via FK)."""
    B = 2
    pose_np = hand_pair.random_pose(B, seed=5)
    pose_np[:, 3:9] = rot6d_from_matrix(np.eye(3)) + 0.1 * np.arange(6)  # non-orthonormal 6-D input
    rng = np.random.default_rng(0)
    weights = {n: rng.normal(size=(B, 2, hand_pair.n_points(n), 3)).astype(np.float32) for n in HandPair.POINT_SETS}
    w_wp = {n: wp.array(w, dtype=wp.vec3, device="cpu") for n, w in weights.items()}

    @wp.kernel
    def dot_loss(x: wp.array3d(dtype=wp.vec3), w: wp.array3d(dtype=wp.vec3), out: wp.array(dtype=float)):
        b, h, i = wp.tid()
        wp.atomic_add(out, 0, wp.dot(x[b, h, i], w[b, h, i]))

    def loss_np(p):
        st = hand_pair.forward(p)
        return sum(float(np.sum(getattr(st, n).numpy().astype(np.float64) * weights[n])) for n in HandPair.POINT_SETS)

    pose = wp.array(pose_np, dtype=float, device="cpu", requires_grad=True)
    tape = wp.Tape()
    with tape:
        st = hand_pair.forward(pose)
        loss = wp.zeros(1, dtype=float, device="cpu", requires_grad=True)
        for n in HandPair.POINT_SETS:
            wp.launch(dot_loss, dim=getattr(st, n).shape, inputs=[getattr(st, n), w_wp[n]], outputs=[loss], device="cpu")
    tape.backward(loss)
    grad = pose.grad.numpy()

    eps = 1e-3
    idx = [(b, k) for b in range(B) for k in range(hand_pair.pose_dim)]
    fd = np.zeros_like(grad)
    for b, k in idx:
        p1, p2 = pose_np.copy(), pose_np.copy()
        p1[b, k] += eps
        p2[b, k] -= eps
        fd[b, k] = (loss_np(p1) - loss_np(p2)) / (2 * eps)
    scale = np.abs(fd).max()
    np.testing.assert_allclose(grad, fd, atol=2e-3 * scale, rtol=2e-2)
    assert np.abs(grad[:, 9:31]).max() > 0.01 and np.abs(grad[:, 40:]).max() > 0.01  # joints of both hands matter


def test_bad_pose_input(hand_pair):
    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError, match="shape"):
        hand_pair.forward(np.zeros((3, 10)))
    bad = hand_pair.random_pose(2)
    bad[0, 4] = np.nan
    with pytest.raises(BimanwarpError, match="NaN"):
        hand_pair.forward(bad)
