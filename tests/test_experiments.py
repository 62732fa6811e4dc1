"""Single-hand baselines, Uni2Bim and the validation sweeps (Warp CPU, tiny sizes).

Only plumbing and physically certain facts are asserted -- never success numbers.
"""

import csv
from dataclasses import replace

import numpy as np
import pytest

from bimanwarp import experiments as X
from bimanwarp.config import DEFAULT_VALIDATION
from bimanwarp.energy import Energy
from bimanwarp.grasps import ENERGY_TERMS
from bimanwarp.hand import HandPair
from bimanwarp.init import PARK_DISTANCE, initialize, park_hand, park_pose
from bimanwarp.library import load_objects
from bimanwarp.optimize import synthesize, uni2bim
from bimanwarp.validate import penetration_depths

#: a 3-control-step lift test: exercises the whole validator, says nothing about success
FAST = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, duration=0.05))


@pytest.fixture(scope="module")
def hands():
    return HandPair(device="cpu")


@pytest.fixture(scope="module")
def obj():
    return load_objects("library:1", diameter=0.2)[0]


@pytest.mark.parametrize("mode", ["right", "left"])
def test_single_hand_energy_ignores_the_other_hand(obj, hands, mode):
    pose, contacts = initialize(obj, hands, 3, seed=1, hand_mode=mode)
    other = 1 if mode == "right" else 0
    hd = hands.hand_dim
    sl = slice(other * hd, (other + 1) * hd)
    assert np.array_equal(pose[0, sl], park_pose(hands, other))
    e = Energy(obj, hands, hand_mode=mode)
    assert not e.bimanual
    v, g = e.value_and_grad(pose, contacts)
    assert np.all(np.isfinite(v)) and np.abs(g[:, sl]).max() == 0.0 and np.abs(g).max() > 0
    moved, c2 = pose.copy(), contacts.copy()
    moved[:, sl.start:sl.start + 3] += 1.0  # the parked hand moves 1.7 m
    moved[:, sl.start + 9:sl.stop] = 0.3  # and bends every joint
    c2[:, other * 4:(other + 1) * 4] = 7
    # even placed on the active hand, the other hand changes nothing
    on_top = pose.copy()
    on_top[:, sl] = pose[:, slice((1 - other) * hd, (2 - other) * hd)]
    base = e.terms(pose, contacts)
    for p, c in ((moved, c2), (on_top, contacts)):
        t = e.terms(p, c)
        for k in base:
            np.testing.assert_array_equal(t[k], base[k])
    assert np.all(base["bimpen"] == 0)
    # DexGraspNet's single-hand energy: E_vew is reported but not weighted
    w = dict(zip(ENERGY_TERMS, e.weight_values))
    assert w["vew"] == 0.0 and np.all(base["vew"] > 0)
    np.testing.assert_allclose(base["total"], sum(w[k] * base[k] for k in ENERGY_TERMS), rtol=1e-5)
    assert dict(zip(ENERGY_TERMS, Energy(obj, hands).weight_values))["vew"] == 0.5
    # the active hand's initial pose is the bimanual initialization's
    both, cb = initialize(obj, hands, 3, seed=1)
    act = slice((1 - other) * hd, (2 - other) * hd)
    np.testing.assert_array_equal(pose[:, act], both[:, act])
    np.testing.assert_array_equal(contacts, cb)


def test_hand_mode_rejected(obj, hands):
    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError):
        Energy(obj, hands, hand_mode="third")
    assert Energy(obj, hands).frozen_dims() is None


@pytest.fixture(scope="module")
def single(obj, hands):
    return {m: synthesize(obj, 2, 20, seed=3, device="cpu", hands=hands, hand_mode=m) for m in ("right", "left")}


def test_single_hand_synthesis_keeps_the_other_hand_parked(obj, hands, single):
    hd = hands.hand_dim
    for mode, g in single.items():
        other = 1 if mode == "right" else 0
        assert g.meta["hand_mode"] == mode and len(g) == 2
        np.testing.assert_array_equal(g.pose[:, other * hd:(other + 1) * hd], np.tile(park_pose(hands, other), (2, 1)))
        assert np.all(g.terms["bimpen"] == 0)
        # the parked hand is nowhere near the object: with the active hand parked too, the
        # nearest hand point is ~PARK_DISTANCE away and nothing penetrates
        both_parked = park_hand(g.pose, hands, 1 - other)
        pen = penetration_depths(obj, hands, both_parked)
        assert np.all(pen.clearance > 0.9 * PARK_DISTANCE) and np.all(pen.total == 0)
        # the parked hand's penetration is not part of the grasp's penetration
        pen_g = penetration_depths(obj, hands, g.pose)
        assert np.all(pen_g.inter_hand == 0)


def test_uni2bim_is_the_concatenation(obj, hands, single):
    r, l = single["right"], single["left"]
    # the hands of one initialization draw pair up: here both runs kept chain 0's hands, only one
    # kept chain 1's or 3's, so the grasp is the one pair that exists (no hand of another draw)
    r, l = r.select([0, 1]), l.select([0, 1])
    r.meta["chains"], l.meta["chains"] = [0, 1], [0, 3]
    u = uni2bim(obj, r, l, hands=hands)
    hd = hands.hand_dim
    np.testing.assert_array_equal(u.pose, np.concatenate([r.pose[:1, :hd], l.pose[:1, hd:]], axis=1))
    np.testing.assert_array_equal(u.contacts, np.concatenate([r.contacts[:1, :4], l.contacts[:1, 4:]], axis=1))
    assert u.meta["hand_mode"] == "uni2bim" and u.meta["chains"] == [0]
    ref = Energy(obj, hands).terms(u.pose, u.contacts)
    np.testing.assert_allclose(u.energy, ref["total"], rtol=1e-6)
    # without the record (older files) grasp i pairs with grasp i
    del r.meta["chains"]
    assert len(uni2bim(obj, r, l, hands=hands)) == 2
    # n: the pairs best by the two hands' summed E_fc
    r.meta["chains"], l.meta["chains"] = [0, 1], [0, 1]
    fc = r.terms["fc"] + l.terms["fc"]
    assert uni2bim(obj, r, l, hands=hands, n=1).meta["chains"] == [int(np.argmin(fc))]


def test_oversampled_uni2bim_pairs_every_draw(obj, hands, monkeypatch):
    """K = 2 (the default): the single-hand runs keep all 2n chains for Uni2Bim and its n pairs
    are cut jointly, each of one draw; the right / left baselines cut from those runs are exactly
    what synthesize returns for them."""
    import bimanwarp.optimize as O

    calls = []
    real = O.synthesize
    monkeypatch.setattr(O, "synthesize", lambda *a, **k: calls.append((a[1], k["hand_mode"], k["cfg"].mala.oversample)) or real(*a, **k))
    sets = X.synthesize_modes(obj, 2, 20, 3, "cpu", hands, ("uni2bim", "left", "right"))
    assert calls == [(4, "right", 1.0), (4, "left", 1.0)]  # one run per hand, every chain kept
    u = sets["uni2bim"]
    assert len(u) == 2 and len(set(u.meta["chains"])) == 2 and set(u.meta["chains"]) <= set(range(4))
    assert u.meta["pair_selection"] == {"candidates": 4, "kept": 2, "by": "fc"} and u.meta["batch"] == 2
    from bimanwarp.dataset import object_seed

    s = object_seed(3, obj.name)
    for m in ("right", "left"):
        direct = real(obj, 2, 20, seed=s, device="cpu", hands=hands, hand_mode=m)
        got = sets[m]
        for a in ("pose", "contacts", "energy"):
            np.testing.assert_array_equal(getattr(got, a), getattr(direct, a))
        assert got.meta["chains"] == direct.meta["chains"] and got.meta["selection"] == direct.meta["selection"]
        assert got.meta["batch"] == direct.meta["batch"] == 2 and got.meta["config"] == direct.meta["config"]
    # each pair: the right hand of the right-only run's chain c and the left hand of the left-only run's chain c
    one = replace(X.DEFAULT, mala=replace(X.DEFAULT.mala, oversample=1.0))
    r, l = (real(obj, 4, 20, seed=s, device="cpu", hands=hands, cfg=one, hand_mode=m) for m in ("right", "left"))
    hd = hands.hand_dim
    for i, c in enumerate(u.meta["chains"]):
        np.testing.assert_array_equal(u.pose[i], np.concatenate([r.pose[r.meta["chains"].index(c), :hd], l.pose[l.meta["chains"].index(c), hd:]]))


def test_tally_counts_grasps_that_never_came_as_failures():
    out = X._Outcome([True, False, True], ["ok", "slipped", "ok"])
    t = X._tally([out], expected=4)  # one of the 4 asked for was dropped (non-finite)
    assert (t["grasps"], t["success"], t["dropped"], t["slipped"]) == (4, 2, 1, 1) and t["success_rate_pct"] == 50.0
    assert X._tally([out])["grasps"] == 3 and X._tally([out])["dropped"] == 0


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_density_and_friction_validate_the_same_grasps(obj, hands, tmp_path, monkeypatch):
    import bimanwarp.optimize as O
    import bimanwarp.validate as V

    synth_calls, seen = [], []
    real_synth, real_validate = O.synthesize, V.validate
    monkeypatch.setattr(O, "synthesize", lambda *a, **k: synth_calls.append(k.get("hand_mode")) or real_synth(*a, **k))
    monkeypatch.setattr(V, "validate", lambda o, g, **k: seen.append((k["cfg"].lift.density, k["cfg"].lift.friction, g.pose.copy()))
                        or real_validate(o, g, **k))
    table = X.run_density_sweep([obj], 2, 10, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands)
    assert synth_calls == ["both"]
    assert [s[0] for s in seen] == [500.0, 2500.0, 5000.0] and all(s[1] == 3.0 for s in seen)
    assert all(np.array_equal(s[2], seen[0][2]) for s in seen)
    for v in ("71.42", "54.03", "41.02"):
        assert v in table
    rows = _rows(tmp_path / "density.csv")
    assert [float(r["density"]) for r in rows] == [500.0, 2500.0, 5000.0]
    assert all(int(r["grasps"]) == 2 and 0 <= int(r["success"]) <= 2 for r in rows)
    assert (tmp_path / "density.png").stat().st_size > 1000

    seen.clear()
    synth_calls.clear()
    table = X.run_friction_sweep([obj], 2, 10, device="cpu", out_dir=tmp_path / "f", vcfg=FAST, hands=hands)  # its own work folder
    assert synth_calls == ["both"] and [s[1] for s in seen] == list(X.FRICTIONS)
    assert all(s[0] == 2500.0 for s in seen) and all(np.array_equal(s[2], seen[0][2]) for s in seen)
    for v in ("45.40", "47.04", "49.32", "51.14", "52.44", "54.03"):
        assert v in table
    assert len(_rows(tmp_path / "f" / "friction.csv")) == 6 and (tmp_path / "f" / "friction.png").exists()


def test_sweeps_resume_from_their_work_folder(obj, hands, tmp_path, monkeypatch):
    """An interrupted sweep redoes only what it had not finished; a damaged work file is redone;
    resume=False recomputes all and gives the same table."""
    import bimanwarp.optimize as O
    import bimanwarp.validate as V

    synth, valid, stop_at = [], [], [2]
    real_synth, real_validate = O.synthesize, V.validate

    def validate(o, g, **k):
        valid.append(k["cfg"].lift.density)
        if len(valid) == stop_at[0]:
            raise KeyboardInterrupt  # the run is killed during its second validation
        return real_validate(o, g, **k)

    monkeypatch.setattr(O, "synthesize", lambda *a, **k: synth.append(k.get("hand_mode")) or real_synth(*a, **k))
    monkeypatch.setattr(V, "validate", validate)
    run = lambda **k: X.run_density_sweep([obj], 2, 10, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands, **k)  # noqa: E731
    with pytest.raises(KeyboardInterrupt):
        run()
    assert synth == ["both"] and valid == [500.0, 2500.0] and not (tmp_path / "density.csv").exists()
    work = sorted(p.name for p in (tmp_path / X.WORK).iterdir())
    assert len(work) == 2 and sum("-synth-both-" in n for n in work) == 1  # the grasps and the finished validation, no temp file
    synth.clear(), valid.clear()
    stop_at[0] = -1
    resumed = run()
    assert synth == [] and valid == [2500.0, 5000.0]  # nothing done twice
    rows = _rows(tmp_path / "density.csv")
    # a damaged grasp file is synthesized again (the same grasps: the outcomes, keyed by the poses, still count),
    # a truncated outcome file is validated again
    (tmp_path / X.WORK / next(n for n in work if "-synth-" in n)).write_bytes(b"not an npz")
    outcome = next((tmp_path / X.WORK).glob("*-valid-*.npz"))
    outcome.write_bytes(outcome.read_bytes()[:40])
    synth.clear(), valid.clear()
    assert run() == resumed and synth == ["both"] and len(valid) == 1
    synth.clear(), valid.clear()
    assert run(resume=False) == resumed and synth == ["both"] and len(valid) == 3
    assert _rows(tmp_path / "density.csv") == rows
    # baselines into the same folder: the bimanual grasps and their rho 2500 outcome are density's
    synth.clear(), valid.clear()
    X.run_baselines([obj], 2, 10, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands)
    assert synth == ["right", "left"] and len(valid) == 3  # uni2bim, left, right
    assert _rows(tmp_path / "baselines.csv")[0]["success"] == next(r for r in rows if float(r["density"]) == 2500.0)["success"]


def test_baselines_table(obj, hands, tmp_path):
    table = X.run_baselines([obj], 2, 10, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands)
    rows = _rows(tmp_path / "baselines.csv")
    assert [r["method"] for r in rows] == ["bimanual", "uni2bim", "left", "right"]
    assert all(int(r["grasps"]) == 2 for r in rows)
    for v in ("54.03", "45.26", "41.48", "41.95"):
        assert v in table
    assert (tmp_path / "baselines.png").exists()
    assert table.splitlines()[0].startswith("| method")


def test_sweeps_refuse_loaded_objects_of_another_diameter(obj, hands, tmp_path):
    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError, match="another diameter than the sweep's 0.3 m"):  # obj is at 0.2 m
        X.run_baselines([obj], 1, 2, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands, diameter=0.3)


def test_diameter_sweep(hands, tmp_path):
    table = X.run_diameter_sweep("library:1", 1, 5, device="cpu", out_dir=tmp_path, diameters=(0.2, 0.4), vcfg=FAST, hands=hands)
    rows = _rows(tmp_path / "diameter.csv")
    assert [(float(r["diameter"]), r["method"]) for r in rows] == [
        (d, m) for d in (0.2, 0.4) for m in ("bimanual", "left", "right")]
    assert (tmp_path / "diameter.png").exists() and table.count("\n") == 1 + len(rows)
    assert X.DIAMETERS == (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)


def test_ddpm_evaluation_on_held_out_objects(tmp_path, hands, capsys, monkeypatch):
    import json
    from dataclasses import asdict

    import bimanwarp.dataset as D
    import bimanwarp.ddpm.sample as S
    from bimanwarp.ddpm.train import ModelConfig, TrainConfig, train

    def all_ok(obj, grasps):  # plumbing only: mark every grasp successful so there is training data
        return {"success": np.ones(len(grasps), bool)}

    # recorded in the manifest as the protocol the shards were validated with (FAST, the evaluation's)
    all_ok.protocol = {"validator": "test", "config": json.loads(json.dumps(asdict(FAST)))}

    D.run_dataset("library:2", 3, tmp_path / "ds", steps=3, seed=0, device="cpu", validate_fn=all_ok, hands=hands)
    tiny = ModelConfig(feature_dim=32, widths=(64, 32), point_widths=(16, 32), T=20, beta_start=1e-3, beta_end=0.3)
    ck = train(tmp_path / "ds", tmp_path / "ck", TrainConfig(steps=3, batch=4, n_points=64, test_fraction=0.5, ckpt_every=3, model=tiny), device="cpu")
    assert len(ck["test_objects"]) == 1 and len(ck["train_objects"]) == 1
    seeds, real = [], S.sample_grasps
    monkeypatch.setattr(S, "sample_grasps", lambda obj, *a, **k: seeds.append((obj.name, k["seed"])) or real(obj, *a, **k))
    both = ck["test_objects"] + ck["train_objects"]
    X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", grasps_per_object=1, device="cpu", out_dir=tmp_path / "two", vcfg=FAST, hands=hands,
                    objects=both, seed=5)
    assert seeds == [(n, D.object_seed(5, n)) for n in both] and seeds[0][1] != seeds[1][1]  # each object its own noise
    # resume: a run interrupted on its second object samples only that one when rerun, and ends with the same table as
    # an uninterrupted run; a rerun of a finished run samples and validates nothing
    def interrupted(obj, *a, **k):
        if obj.name == both[1]:
            raise KeyboardInterrupt
        return real(obj, *a, **k)

    kw = dict(grasps_per_object=1, device="cpu", vcfg=FAST, hands=hands, objects=both, seed=5)
    monkeypatch.setattr(S, "sample_grasps", interrupted)
    with pytest.raises(KeyboardInterrupt):
        X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", out_dir=tmp_path / "res", **kw)
    seeds.clear()
    monkeypatch.setattr(S, "sample_grasps", lambda obj, *a, **k: seeds.append((obj.name, k["seed"])) or real(obj, *a, **k))
    X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", out_dir=tmp_path / "res", **kw)
    assert [n for n, _ in seeds] == [both[1]]
    t_two = X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", out_dir=tmp_path / "two", **kw)
    assert [n for n, _ in seeds] == [both[1]]  # "two" finished above: nothing sampled again
    drop = ("grasps_per_s",)  # the measured speeds differ between the runs
    assert [{k: v for k, v in r.items() if k not in drop} for r in _rows(tmp_path / "res" / "ddpm.csv")] == \
        [{k: v for k, v in r.items() if k not in drop} for r in _rows(tmp_path / "two" / "ddpm.csv")]
    monkeypatch.setattr(S, "sample_grasps", lambda *a, **k: pytest.fail("a finished object was sampled again"))
    import bimanwarp.validate as V

    monkeypatch.setattr(V, "validate", lambda *a, **k: pytest.fail("a finished validation was run again"))
    assert X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", out_dir=tmp_path / "two", **kw) == t_two
    monkeypatch.undo()
    monkeypatch.setattr(S, "sample_grasps", real)
    table = X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", grasps_per_object=2, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands)
    assert "54.06" in table and "3.72" in table and "families also in training" in table
    rows = (tmp_path / "ddpm.csv").read_text().splitlines()
    assert len(rows) == 2 and "H_mean" in rows[0]
    assert float(_rows(tmp_path / "ddpm.csv")[0]["mala_pct"]) == 100.0  # the shards' own grasps, all marked successful
    assert float(_rows(tmp_path / "ddpm.csv")[0]["diameter"]) == pytest.approx(0.3)  # the dataset's (library default) size
    # validated at friction 0.5, the DDPM's grasps are no match for the shards' outcomes at 3.0: no reference
    mu = replace(FAST, lift=replace(FAST.lift, friction=0.5))
    X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", grasps_per_object=1, device="cpu", out_dir=tmp_path / "mu", vcfg=mu, hands=hands)
    assert np.isnan(float(_rows(tmp_path / "mu" / "ddpm.csv")[0]["mala_pct"]))
    assert "MALA, same objects (%)" in table
    assert (tmp_path / "ddpm.png").exists()
    X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", grasps_per_object=2, device="cpu", out_dir=tmp_path, vcfg=FAST, hands=hands,
                    oversample=2, select_by="fc")
    row = _rows(tmp_path / "ddpm.csv")[0]
    assert row["method"] == "ddpm (ddpm), best of 2x by fc, post-process 100 steps at T 0.001" and int(float(row["grasps"])) == 2
    # a time budget that the first object already spends: the table covers it alone and names the one left out
    table = X.run_ddpm_eval(tmp_path / "ck", tmp_path / "ds", grasps_per_object=2, device="cpu", out_dir=tmp_path / "cut", vcfg=FAST,
                            hands=hands, objects=both, max_minutes=1e-6)
    row = _rows(tmp_path / "cut" / "ddpm.csv")[0]
    assert int(float(row["objects"])) == 1 and int(float(row["grasps"])) == 2
    assert f"after 1 of 2 objects; left out: {both[1]}" in table
    # the CVAE baseline's checkpoint, on the same split: its own label and the paper's 11.85 %
    ckc = train(tmp_path / "ds", tmp_path / "ckc", TrainConfig(steps=3, batch=4, n_points=64, test_fraction=0.5, ckpt_every=3,
                                                               model=replace(tiny, kind="cvae", latent_dim=4)), device="cpu")
    assert ckc["test_objects"] == ck["test_objects"]
    table = X.run_ddpm_eval(tmp_path / "ckc", tmp_path / "ds", grasps_per_object=1, device="cpu", out_dir=tmp_path / "cvae", vcfg=FAST, hands=hands)
    row = _rows(tmp_path / "cvae" / "ddpm.csv")[0]
    assert row["method"] == "cvae, post-process 100 steps at T 0.001" and float(row["paper_pct"]) == 11.85 and "11.85" in table
    assert "reports none for its CVAE" in table
    # the CLI on the training object (--train-objects) with other post-process settings
    from bimanwarp.cli import main

    assert main(["experiment", "ddpm", "--ckpt", str(tmp_path / "ck"), "--data", str(tmp_path / "ds"), "--train-objects", "1",
                 "--grasps-per-object", "1", "--post-steps", "2", "--post-temperature", "0.01", "--device", "cpu",
                 "--max-minutes", "30", "--out", str(tmp_path / "seen")]) == 0
    row = _rows(tmp_path / "seen" / "ddpm.csv")[0]
    assert row["method"] == "ddpm (ddpm), post-process 2 steps at T 0.01" and int(float(row["grasps"])) == 1
    assert row["seen_families"] == "1"
    assert row["paper_pct"] == ""  # the paper's figure is for unseen objects: none beside a training object
    assert "objects: 1 training objects" in capsys.readouterr().out
    # tools/ddpm_precision.py (denoising test) on the training object: one JSON line, one row per t0
    import json
    import subprocess
    import sys
    from pathlib import Path

    tool = Path(__file__).resolve().parents[1] / "tools" / "ddpm_precision.py"
    out = subprocess.run([sys.executable, str(tool), "--ckpt", str(tmp_path / "ck"), "--data", str(tmp_path / "ds"), "--object", ck["train_objects"][0],
                          "--t0", "3,10", "--n", "2", "--device", "cpu", "--no-validate"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert [r["t0"] for r in res["results"]] == [3, 10] and res["grasps"] == 2
    assert all(np.isfinite(r["translation_err_mm"]) and r["noise_sigma"] > 0 for r in res["results"])


def test_a_flipped_bit_in_a_work_file_is_redone_not_a_traceback(tmp_path):
    """A sweep's work file (deflate-compressed npz) with a bad block reads as unreadable (zlib.error among
    errors.NPZ_READ_ERRORS), so the sweep redoes it."""
    from tests.test_dataset import _flip_member

    path = tmp_path / "o-valid-x.npz"
    X._keep(path, {"success": np.ones(4096, bool), "reason": np.array(["ok"] * 4096)})
    assert X._resumed(path, X._Outcome.load, True).success.all()
    _flip_member(path, "reason.npy")
    assert X._resumed(path, X._Outcome.load, True) is None
