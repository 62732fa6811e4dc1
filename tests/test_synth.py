"""Initialization, MALA and the `bimanwarp synth` command on Warp CPU."""

import numpy as np
import pytest

from bimanwarp.assets import demo_scene_path
from bimanwarp.cli import main
from bimanwarp.energy import Energy
from bimanwarp.errors import BimanwarpError
from bimanwarp.grasps import GraspSet
from bimanwarp.init import initialize
from bimanwarp.optimize import MalaOptimizer, synthesize
from bimanwarp.usd import check_usd, load_scene_objects, read_grasps


@pytest.fixture(scope="module")
def demo_object():
    return load_scene_objects(demo_scene_path())[0]


def test_initialization(hand_pair, demo_object):
    pose, contacts = initialize(demo_object, hand_pair, 64, seed=5)
    again, contacts2 = initialize(demo_object, hand_pair, 64, seed=5)
    np.testing.assert_array_equal(pose, again)
    np.testing.assert_array_equal(contacts, contacts2)
    assert not np.array_equal(pose, initialize(demo_object, hand_pair, 64, seed=6)[0])
    t, R, q = hand_pair.split_pose(pose)
    assert np.all((q >= hand_pair.joint_lower - 1e-6) & (q <= hand_pair.joint_upper + 1e-6))
    assert contacts.shape == (64, 8) and contacts.min() >= 0 and contacts.max() < hand_pair.n_points("contact_candidates")
    # opposite sides: the two palms are on either side of the object's vertical axis
    assert np.all(np.einsum("bi,bi->b", t[:, 0, :2], t[:, 1, :2]) < 0)
    # palms face the object: the palm normal points towards the object's centre (within the cone + tilt)
    palm_normal = np.einsum("bhij,j->bhi", R, hand_pair.spec.palm_normal)
    to_centre = -t / np.linalg.norm(t, axis=-1, keepdims=True)
    assert np.mean(np.einsum("bhi,bhi->bh", palm_normal, to_centre) > 0.2) > 0.9
    # no initial penetration of the object, hands within reach distance of it
    st = hand_pair.forward(pose)
    d, _, _ = demo_object.signed_distance(st.surface_points.numpy().reshape(-1, 3))
    d = d.reshape(64, -1)
    assert np.mean(d.min(1) > 0) > 0.95
    assert np.all(d.min(1) < 0.3)


def test_mala_lowers_energy_and_stays_finite(hand_pair, demo_object):
    history = []
    g = synthesize(demo_object, 8, steps=300, seed=0, device="cpu", hands=hand_pair, history=history)
    first, last = history[0][1], history[-1][1]
    assert last < 0.5 * first, (first, last)
    assert np.all(np.isfinite(g.pose)) and np.all(np.isfinite(g.energy))
    for v in g.terms.values():
        assert np.all(np.isfinite(v))
    # the stored energies are those of the returned poses
    E = Energy(demo_object, hand_pair)
    np.testing.assert_allclose(E.terms(g.pose, g.contacts)["total"], g.energy, rtol=1e-4, atol=1e-4)
    # the joint clamp keeps every joint in range
    _, _, q = hand_pair.split_pose(g.pose)
    assert np.all((q >= hand_pair.joint_lower - 1e-6) & (q <= hand_pair.joint_upper + 1e-6))


def test_same_seed_same_result(hand_pair, demo_object):
    a = synthesize(demo_object, 4, steps=40, seed=3, device="cpu", hands=hand_pair)
    b = synthesize(demo_object, 4, steps=40, seed=3, device="cpu", hands=hand_pair)
    c = synthesize(demo_object, 4, steps=40, seed=4, device="cpu", hands=hand_pair)
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.contacts, b.contacts)
    np.testing.assert_array_equal(a.energy, b.energy)
    assert not np.array_equal(a.pose, c.pose)


def test_rmsprop_per_chain_makes_chains_independent(hand_pair, demo_object):
    """MalaConfig.rmsprop_per_chain: a chain steps by its own gradient scale, so chain 0 runs the
    same path in a batch of 3 as alone; with the batch-mean statistic (default) the others change it."""
    from dataclasses import replace

    from bimanwarp.config import DEFAULT

    pose, contacts = initialize(demo_object, hand_pair, 3, seed=2)
    E = Energy(demo_object, hand_pair)

    def chain0(n, per_chain):
        opt = MalaOptimizer(E, pose[:n], contacts[:n], replace(DEFAULT.mala, rmsprop_per_chain=per_chain, switch_prob=0.0), seed=0)
        opt.run(15)
        return opt.result()["pose"][0]

    np.testing.assert_allclose(chain0(3, True), chain0(1, True), rtol=0, atol=1e-6)
    assert np.abs(chain0(3, False) - chain0(1, False)).max() > 1e-4


def test_nan_grasp_does_not_poison_the_batch(hand_pair, demo_object):
    pose, contacts = initialize(demo_object, hand_pair, 4, seed=0)
    pose[0, 0] = np.nan  # a corrupt grasp: NaN everywhere downstream
    E = Energy(demo_object, hand_pair)
    opt = MalaOptimizer(E, pose, contacts, seed=0)
    opt.run(20)
    r = opt.result()
    st = opt.stats()
    assert st.rejected_nonfinite > 0
    assert not np.isfinite(r["energy"][0])  # dropped: marked with an infinite energy
    assert np.all(np.isfinite(r["energy"][1:])) and np.all(np.isfinite(r["pose"][1:]))
    assert np.all(np.isfinite(opt.ema.numpy()))


def test_synthesize_drops_and_counts_nonfinite(hand_pair, demo_object, monkeypatch):
    import bimanwarp.init as init_mod

    real = init_mod.initialize

    def corrupt(*a, **k):
        pose, contacts = real(*a, **k)
        pose[1, 32] = np.inf  # a left-hand translation (joints would be clamped back)
        return pose, contacts

    monkeypatch.setattr(init_mod, "initialize", corrupt)
    from dataclasses import replace

    from bimanwarp.config import DEFAULT

    plain = replace(DEFAULT, mala=replace(DEFAULT.mala, oversample=1.0))
    g = synthesize(demo_object, 4, steps=5, seed=0, device="cpu", hands=hand_pair, cfg=plain)
    assert len(g) == 3 and g.meta["dropped_nonfinite"] == 1
    assert np.all(np.isfinite(g.pose)) and np.all(np.isfinite(g.energy))
    # with the default oversampling the non-finite chain ranks last and the cut leaves it out
    g = synthesize(demo_object, 4, steps=5, seed=0, device="cpu", hands=hand_pair)
    assert len(g) == 4 and g.meta["dropped_nonfinite"] == 0 and g.meta["selection"]["candidates"] == 8
    assert np.all(np.isfinite(g.pose)) and np.all(np.isfinite(g.energy))


def test_synth_cli_writes_usd_and_npz(tmp_path, capsys):
    out = tmp_path / "grasps.usda"
    rc = main(["synth", "--batch", "3", "--steps", "30", "--device", "cpu", "--out", str(out), "--plot"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "all three" in text and "fc" in text
    assert out.exists() and out.with_suffix(".npz").exists() and out.with_suffix(".png").exists()
    g_usd, g_npz = read_grasps(out), GraspSet.load_npz(out.with_suffix(".npz"))
    np.testing.assert_array_equal(g_usd.pose, g_npz.pose)
    np.testing.assert_array_equal(g_usd.energy, g_npz.energy)
    assert len(g_usd) == 3 and g_usd.meta["steps"] == 30
    assert check_usd(out) == []


def test_synth_cli_bad_input(tmp_path, capsys):
    assert main(["synth", "--batch", "0", "--device", "cpu"]) == 2
    assert "--batch" in capsys.readouterr().err
    assert main(["synth", "--mesh", str(tmp_path / "missing.obj"), "--device", "cpu"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["synth", "--device", "tpu:7"]) == 2
    assert "device" in capsys.readouterr().err
    assert main(["synth", "--out", str(tmp_path / "x.txt"), "--device", "cpu"]) == 2
    assert main(["synth", "--object", "nope", "--device", "cpu"]) == 2
    assert "no object named" in capsys.readouterr().err
    with pytest.raises(BimanwarpError):
        synthesize(load_scene_objects(demo_scene_path())[0], 0, steps=1, device="cpu")


def test_hard_penetration_limit_holds_in_mala(hand_pair, demo_object):
    """MalaConfig.hard_penetration: no accepted step takes E_selfpen / E_bimpen above the limit
    (or above the current value, for a state already beyond it)."""
    from dataclasses import replace

    from bimanwarp.config import DEFAULT

    limit = 1e-4  # small, so that the unconstrained run below exceeds it
    E = Energy(demo_object, hand_pair)
    pose, contacts = initialize(demo_object, hand_pair, 8, seed=11)
    start = E.terms(pose, contacts)
    cfg = replace(DEFAULT.mala, hard_penetration=limit)
    opt = MalaOptimizer(E, pose, contacts, cfg, seed=11)
    worst = {t: start[t].copy() for t in cfg.hard_terms}
    for _ in range(6):
        opt.run(25)
        r = opt.result()
        for t in cfg.hard_terms:
            assert np.all(r["terms"][t] <= np.maximum(limit, worst[t]) + 1e-7), t
            worst[t] = r["terms"][t].copy()
    # without the limit the same run goes above it somewhere (the case exercises the limit)
    free = MalaOptimizer(E, pose, contacts, replace(DEFAULT.mala, hard_penetration=0.0), seed=11)
    peak = np.zeros(8)
    for _ in range(6):
        free.run(25)
        peak = np.maximum(peak, free.result()["terms"]["selfpen"])
    assert np.any(peak > np.maximum(limit, start["selfpen"]))


def test_keep_cuts_the_batch_and_goes_on(hand_pair, demo_object):
    """MalaOptimizer.keep: the kept chains carry their pose, contacts, energy and gradient; the
    step counter and RMSProp statistics carry over; stepping goes on with the smaller batch."""
    E = Energy(demo_object, hand_pair)
    pose, contacts = initialize(demo_object, hand_pair, 5, seed=2)
    opt = MalaOptimizer(E, pose, contacts, seed=2)
    opt.step(4)
    before = opt.result()
    grad, ema, counter = opt.grad.numpy().copy(), opt.ema.numpy().copy(), opt.step_counter.numpy().copy()
    idx = [3, 0]
    opt.keep(idx)
    after = opt.result()
    assert opt.batch == 2
    np.testing.assert_array_equal(after["pose"], before["pose"][idx])
    np.testing.assert_array_equal(after["contacts"], before["contacts"][idx])
    np.testing.assert_array_equal(after["energy"], before["energy"][idx])
    np.testing.assert_array_equal(opt.grad.numpy(), grad[idx])
    np.testing.assert_array_equal(opt.ema.numpy(), ema)
    np.testing.assert_array_equal(opt.step_counter.numpy(), counter)
    opt.step(3)
    r = opt.result()
    assert r["pose"].shape == (2, pose.shape[1]) and np.all(np.isfinite(r["energy"]))
    np.testing.assert_allclose(E.terms(r["pose"], r["contacts"])["total"], r["energy"], rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError):
        opt.keep([2])


def test_oversample_keeps_the_lowest_energy_chains(hand_pair, demo_object):
    """MalaConfig.oversample: ceil(K B) chains, the B of lowest energy after select_step go on."""
    from dataclasses import replace

    from bimanwarp.config import DEFAULT

    cfg = replace(DEFAULT, mala=replace(DEFAULT.mala, oversample=2.5, select_step=10, select_by="energy"))
    g = synthesize(demo_object, 2, steps=20, seed=4, device="cpu", hands=hand_pair, cfg=cfg)
    sel = g.meta["selection"]
    assert len(g) == 2 and sel["candidates"] == 5 and sel["kept"] == 2 and sel["at_step"] == 10
    assert sel["energy_cutoff"] <= sel["candidate_max_energy"]
    # the same chains run alone for the first 10 steps: the kept ones are the 2 lowest of the 5
    E = Energy(demo_object, hand_pair)
    pose, contacts = initialize(demo_object, hand_pair, 5, seed=4)
    opt = MalaOptimizer(E, pose, contacts, cfg.mala, seed=4)
    opt.step(10)
    e = opt.result()["energy"]
    assert np.sort(e)[1] == pytest.approx(sel["energy_cutoff"])
    again = synthesize(demo_object, 2, steps=20, seed=4, device="cpu", hands=hand_pair, cfg=cfg)
    np.testing.assert_array_equal(g.pose, again.pose)
    plain = replace(DEFAULT, mala=replace(DEFAULT.mala, oversample=1.0))
    assert "selection" not in synthesize(demo_object, 2, steps=2, seed=4, device="cpu", hands=hand_pair, cfg=plain).meta
    default = synthesize(demo_object, 2, steps=2, seed=4, device="cpu", hands=hand_pair).meta["selection"]
    assert default == {**default, "candidates": 4, "kept": 2, "at_step": 2, "by": "fc"}  # the default: best 2 of 4 by E_fc, at the end
    late = synthesize(demo_object, 2, steps=3, seed=4, device="cpu", hands=hand_pair, cfg=cfg)  # select_step beyond the run: at its end
    assert late.meta["selection"]["at_step"] == 3 and len(late) == 2
    for bad in (0.5, float("nan")):
        with pytest.raises(BimanwarpError):
            synthesize(demo_object, 2, steps=2, device="cpu", hands=hand_pair, cfg=replace(DEFAULT, mala=replace(DEFAULT.mala, oversample=bad)))
    assert main(["synth", "--oversample", "0.5", "--device", "cpu"]) == 2


def test_selection_order_by_energy_and_by_force_closure():
    """selection_order: "energy" ranks by total energy, "fc" by E_fc; non-finite chains come last."""
    from bimanwarp.optimize import selection_order

    energy = np.array([5.0, 1.0, np.nan, 3.0, 2.0])
    terms = {"fc": np.array([0.1, 0.9, 0.0, 0.2, np.inf])}
    assert selection_order(energy, terms, "energy").tolist() == [1, 4, 3, 0, 2]
    assert selection_order(energy, terms, "fc").tolist() == [0, 3, 1, 2, 4]
    # "check": the chains that pass the geometric check first, each group by E_fc; non-finite still last
    passed = np.array([False, True, True, False, True])
    assert selection_order(energy, terms, "check", passed).tolist() == [1, 0, 3, 2, 4]
    with pytest.raises(ValueError, match="needs passed"):
        selection_order(energy, terms, "check")


def test_oversample_select_by_fc_keeps_the_lowest_force_closure_chains(hand_pair, demo_object):
    """select_by="fc" with the cut at the end of the run: the returned grasps are exactly the
    candidates ``selection_order`` ranks first, here the ones of lowest E_fc."""
    from dataclasses import replace

    from bimanwarp.config import DEFAULT
    from bimanwarp.optimize import selection_order

    cfg = replace(DEFAULT, mala=replace(DEFAULT.mala, oversample=2.5, select_step=10, select_by="fc"))
    g = synthesize(demo_object, 2, steps=10, seed=4, device="cpu", hands=hand_pair, cfg=cfg)
    assert g.meta["selection"]["by"] == "fc" and g.meta["config"]["mala"]["select_by"] == "fc"
    E = Energy(demo_object, hand_pair)
    pose, contacts = initialize(demo_object, hand_pair, 5, seed=4)
    opt = MalaOptimizer(E, pose, contacts, cfg.mala, seed=4)
    opt.step(10)
    r = opt.result()
    best = np.sort(selection_order(r["energy"], r["terms"], "fc")[:2])
    np.testing.assert_allclose(g.terms["fc"], r["terms"]["fc"][best], rtol=1e-6)
    np.testing.assert_allclose(g.pose, r["pose"][best], rtol=1e-6)
    # at this seed the criteria disagree, so the test tells them apart: by energy chains 0 and 2 would stay
    assert not np.array_equal(best, np.sort(np.argsort(r["energy"])[:2]))
    # select_by="check": the candidates passing the validator's geometric check (at the cut, here the end) first, then E_fc
    from bimanwarp.optimize import geometric_check

    g = synthesize(demo_object, 2, steps=10, seed=4, device="cpu", hands=hand_pair, cfg=replace(cfg, mala=replace(cfg.mala, select_by="check")))
    passed = geometric_check(demo_object, hand_pair, r["pose"])
    keep = np.sort(selection_order(r["energy"], r["terms"], "check", passed)[:2])
    np.testing.assert_allclose(g.pose, r["pose"][keep], rtol=1e-6)
    sel = g.meta["selection"]
    assert sel["by"] == "check" and sel["candidates_passed"] == int(passed.sum()) and sel["kept_passed"] == int(passed[keep].sum())
    with pytest.raises(BimanwarpError):
        synthesize(demo_object, 2, steps=2, device="cpu", hands=hand_pair, cfg=replace(cfg, mala=replace(cfg.mala, select_by="dis")))
    with pytest.raises(SystemExit):
        main(["synth", "--oversample", "2", "--select-by", "nope", "--device", "cpu"])
