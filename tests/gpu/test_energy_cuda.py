"""CUDA vs CPU: the same energies and gradients for the same state; MALA with a CUDA graph."""

import numpy as np
import pytest
import warp as wp

pytestmark = pytest.mark.skipif(wp.get_cuda_device_count() == 0 or not wp.is_cpu_available(), reason="needs CUDA and Warp's CPU backend")


def _setup(device):
    from bimanwarp.assets import demo_scene_path
    from bimanwarp.energy import Energy
    from bimanwarp.hand import HandPair
    from bimanwarp.usd import load_scene_objects

    obj = load_scene_objects(demo_scene_path())[0]
    hp = HandPair(device=device)
    return obj, hp, Energy(obj, hp, seed=0)


def test_energies_and_gradients_agree():
    from bimanwarp.grasps import ENERGY_TERMS
    from bimanwarp.init import initialize
    from bimanwarp.optimize import synthesize

    obj, hp_cpu, e_cpu = _setup("cpu")
    _, _, e_gpu = _setup("cuda")
    # states with contact and penetration: a short CPU run from the initialization
    g = synthesize(obj, 32, steps=150, seed=1, device="cpu", hands=hp_cpu)
    pose0, c0 = initialize(obj, hp_cpu, 32, seed=2)
    pose = np.concatenate([g.pose, pose0])
    contacts = np.concatenate([g.contacts, c0])
    t_cpu, t_gpu = e_cpu.terms(pose, contacts), e_gpu.terms(pose, contacts)
    for name in ENERGY_TERMS + ("total",):
        np.testing.assert_allclose(t_gpu[name], t_cpu[name], rtol=1e-4, atol=1e-5, err_msg=name)
    assert t_cpu["objpen"].max() > 0  # the comparison exercises penetration
    v_cpu, g_cpu = e_cpu.value_and_grad(pose, contacts)
    v_gpu, g_gpu = e_gpu.value_and_grad(pose, contacts)
    np.testing.assert_allclose(v_gpu, v_cpu, rtol=1e-4, atol=1e-5)
    scale = np.abs(g_cpu).max(axis=1, keepdims=True)
    err = (np.abs(g_gpu - g_cpu) / scale).max(axis=1)
    # A grasp at a kink of the energy (a closest point on a face's edge, a point on a primitive's
    # boundary) takes a different one-sided gradient when CPU and CUDA rounding differ (seen on the
    # H100: 1 grasp of 64, 7 % on a few entries): allow one in 32, pointing the same way.
    bad = np.flatnonzero(err > 1e-4)
    assert len(bad) <= len(pose) // 32, (bad, err[bad])
    cos = np.sum(g_gpu * g_cpu, axis=1) / (np.linalg.norm(g_gpu, axis=1) * np.linalg.norm(g_cpu, axis=1) + 1e-30)
    assert np.all(cos[bad] > 0.99), cos[bad]


def test_mala_on_cuda_with_graph():
    from bimanwarp.energy import Energy
    from bimanwarp.init import initialize
    from bimanwarp.optimize import MalaOptimizer

    obj, hp, e = _setup("cuda")
    pose, contacts = initialize(obj, hp, 256, seed=0)
    opt = MalaOptimizer(e, pose, contacts, seed=0)
    e0 = opt.stats().mean_energy
    opt.run(300)
    assert opt._graph is not None
    r = opt.result()
    assert np.all(np.isfinite(r["energy"])) and r["energy"].mean() < 0.5 * e0
    # the returned energies are those of the returned poses
    np.testing.assert_allclose(Energy(obj, hp).terms(r["pose"], r["contacts"])["total"], r["energy"], rtol=1e-4, atol=1e-4)
