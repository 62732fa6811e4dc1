"""CPU-CUDA agreement of FK and SDF (skipped without CUDA). Run on the GPU machine:

    python -m pytest tests/gpu -q

Where Warp has no CPU compiler (the device machine's carried packages), the CUDA results
are compared with the float64 references instead (MuJoCo C for FK, trimesh for SDF).
"""

import numpy as np
import pytest
import trimesh
import warp as wp

pytestmark = pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs a CUDA device")


def test_fk_cuda_matches_cpu_and_mujoco():
    from bimanwarp.hand import HandPair
    from tests.test_hand import mujoco_palm_frame_links, tf_to_Rt

    gpu = HandPair(device="cuda")
    pose = gpu.random_pose(4096, seed=1)
    out_gpu = gpu.forward(pose)
    if wp.is_cpu_available():
        ref = HandPair(device="cpu").forward(pose)
        for name in ("body_tf",) + HandPair.POINT_SETS:
            np.testing.assert_allclose(getattr(out_gpu, name).numpy(), getattr(ref, name).numpy(), atol=2e-6)
    t, R, q = gpu.split_pose(pose[:8])
    _, tw = tf_to_Rt(out_gpu.body_tf.numpy()[:8])
    p_ref, _ = mujoco_palm_frame_links(q[:, 0])
    np.testing.assert_allclose(tw[:, 0], np.einsum("bij,bnj->bni", R[:, 0], p_ref) + t[:, 0, None], atol=1e-5)


def test_sdf_cuda_matches_cpu_and_trimesh():
    from bimanwarp.objects import make_object

    s = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    b = trimesh.creation.box((0.3, 0.05, 0.05))
    raw = trimesh.util.concatenate([s, b])  # overlapping pieces: repaired on the GPU too
    obj = make_object(raw.vertices, raw.faces, "probe")
    assert obj.repairs
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, size=(20000, 3))
    d_gpu, n_gpu, _ = obj.signed_distance(pts, device="cuda")
    m = obj.trimesh
    closest, dist, _ = trimesh.proximity.closest_point(m, pts[:2000])
    ref = np.where(m.contains(pts[:2000]), -dist, dist)
    np.testing.assert_allclose(d_gpu[:2000], ref, atol=1e-5)
    if wp.is_cpu_available():
        d_cpu, n_cpu, _ = obj.signed_distance(pts, device="cpu")
        np.testing.assert_allclose(d_gpu, d_cpu, atol=1e-6)
        # a closest point within 1e-4 (barycentric) of an edge takes the face normal on one
        # side of that threshold, the direction to the edge on the other: CPU and CUDA rounding
        # can pick different sides (H100: 28 of 60,000 entries, at most 3.8e-4 apart)
        dn = np.abs(n_gpu - n_cpu).max(axis=1)
        assert np.mean(dn > 1e-4) < 1e-3 and dn.max() < 1e-2, (np.mean(dn > 1e-4), dn.max())
