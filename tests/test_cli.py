"""The `bimanwarp` command: help, info, inspect, dataset (run, resume, export, pack), experiment."""

import csv
import subprocess
import sys
import tarfile

import numpy as np

from bimanwarp.cli import main
from bimanwarp.config import DEFAULT_VALIDATION


def test_help_and_info(capsys):
    r = subprocess.run([sys.executable, "-m", "bimanwarp.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    for cmd in ("synth", "dataset", "experiment", "train-ddpm", "sample", "info", "inspect"):
        assert cmd in r.stdout
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "THJ0" in out and "150 contact candidates" in out


def test_inspect_demo_and_bad_mesh(tmp_path, capsys):
    assert main(["inspect", "--batch", "8", "--device", "cpu"]) == 0
    assert "basin" in capsys.readouterr().out
    bad = tmp_path / "x.obj"
    bad.write_text("not a mesh")
    assert main(["inspect", "--mesh", str(bad), "--device", "cpu"]) == 2
    assert "bimanwarp: error:" in capsys.readouterr().err


def test_dataset_cli_resume_export_pack_and_diversity(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["dataset", "--objects", "library:2", "--grasps-per-object", "2", "--steps", "3", "--out", str(out), "--device", "cpu"]
    assert main(args) == 0
    assert "2 synthesized" in capsys.readouterr().out
    assert main(args) == 0  # the same command again resumes: nothing to do
    assert "0 synthesized, 2 reused" in capsys.readouterr().out
    assert main(["dataset", "export", str(out), "--usd", "--max-grasps", "1"]) == 0
    assert len(list((out / "usd").glob("*.usda"))) == 2
    # --out names the USD folder; one object by name; an unknown name, a folder without a manifest, no --usd: one error line
    assert main(["dataset", "export", str(out), "--usd", "--names", "basin_000", "--max-grasps", "1", "--out", str(tmp_path / "u")]) == 0
    assert [p.name for p in (tmp_path / "u").glob("*.usda")] == ["basin_000.usda"]
    capsys.readouterr()
    for bad in (["dataset", "export", str(out), "--usd", "--names", "nope_000"], ["dataset", "export", str(tmp_path / "u"), "--usd"],
                ["dataset", "export", str(out)]):
        assert main(bad) == 2
        assert capsys.readouterr().err.count("bimanwarp: error:") == 1
    assert main(["dataset", "pack", str(out), str(tmp_path / "ds.tar")]) == 0
    with tarfile.open(tmp_path / "ds.tar") as t:
        assert any(n.endswith("manifest.json") for n in t.getnames())
    assert main(["experiment", "diversity", "--data", str(out), "--out", str(tmp_path / "exp")]) == 0
    printed = capsys.readouterr().out
    assert "| all (2 objects) | 4 |" in printed and "H_mean" in printed
    rows = list(csv.reader(open(tmp_path / "exp" / "diversity.csv")))
    joints = [r for r in rows[1:] if r[0] == "joint"]
    assert len(joints) == 44 and joints[0][1].startswith("right/") and joints[-1][1].startswith("left/")
    from bimanwarp.experiments import diversity
    from bimanwarp.dataset import iter_shards
    whole = [r for r in rows if r[0] == "set" and r[1].startswith("all")][0]
    h_mean, h_std = diversity(np.concatenate([sh.grasps.pose for sh in iter_shards(out)]))
    assert abs(float(whole[3]) - h_mean) < 1e-5 and abs(float(whole[4]) - h_std) < 1e-5  # the CSV's set row = diversity()
    assert abs(np.mean([float(r[3]) for r in joints]) - h_mean) < 1e-5
    assert (tmp_path / "exp" / "diversity.png").stat().st_size > 10_000
    assert main(["dataset", "pack", str(out)]) == 2
    assert main(["experiment", "diversity", "--data", str(out), "--successful"]) == 2  # not validated
    capsys.readouterr()
    assert main(["dataset", "verify", str(out)]) == 0
    assert "2 of 2 shards check out" in " ".join(capsys.readouterr().out.split())  # rich wraps lines
    shards = sorted((out / "shards").glob("*.npz"))
    keep = shards[1].read_bytes()
    shards[1].write_bytes(shards[0].read_bytes())  # one object's shard copied over another's: not read as that object's
    assert main(["experiment", "diversity", "--data", str(out), "--out", str(tmp_path / "exp")]) == 2
    assert f"not the shard the manifest recorded for {shards[1].stem}" in " ".join(capsys.readouterr().err.split())
    shards[1].write_bytes(keep)
    shard = shards[0]
    shard.write_bytes(shard.read_bytes()[:-10])  # a damaged shard
    assert main(["dataset", "verify", str(out)]) == 1
    assert shard.stem in " ".join(capsys.readouterr().out.split())
    assert main(["dataset", "verify", str(tmp_path)]) == 2  # not a dataset folder


def test_synth_validate_and_validate_cli(tmp_path, capsys, short_lift):
    """synth --validate and validate's flags reach the lift test, are named in the summary and recorded
    (lift tests of SHORT_LIFT_STEPS control steps: plumbing; the physics is tests/test_validate*.py's)."""
    import numpy as np
    from pxr import Usd

    from bimanwarp.usd import GRASPS_PATH, read_grasps

    out = tmp_path / "g.usda"
    assert main(["synth", "--batch", "1", "--steps", "5", "--device", "cpu", "--out", str(out), "--validate"]) == 0
    text = capsys.readouterr().out
    assert "success" in text and "per-trial hold rate" in text
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_success"].shape == (1,) and z["valid_displacement"].shape == (1, 6)
        assert z["valid_contacts"].tolist() == ["mujoco"]  # the pipeline that made the verdicts
        assert z["valid_noslip"].tolist() == [0]  # and the noslip sweeps (off)
        assert z["valid_screen_substeps"].tolist() == [0]  # and no screen
        assert z["valid_damping"].tolist() == ["joint"]  # and where Kd acted
        assert z["valid_substeps"].tolist() == [DEFAULT_VALIDATION.lift.substeps]  # and the time step
        assert z["valid_collide_every"].tolist() == [DEFAULT_VALIDATION.lift.substeps]  # one collision pass per control step
    said = " ".join(text.split())
    assert f"MuJoCo-Warp contacts (a collision pass every {DEFAULT_VALIDATION.lift.substeps} substeps)" in said and "Kd as joint damping" in said
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath(GRASPS_PATH)
    assert len(prim.GetAttribute("bimanwarp:valid:success").Get()) == 1
    assert len(read_grasps(out)) == 1  # still a readable grasp stage
    # validate again from the npz with another friction, where K random load directions join the six
    # axis-aligned trials; then under the strict protocol
    assert main(["validate", str(out.with_suffix(".npz")), "--device", "cpu", "--friction", "0.6", "--random-rotations", "2"]) == 0
    assert "friction 0.6" in " ".join(capsys.readouterr().out.split())  # rich wraps lines
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_displacement"].shape == (1, 8)
    assert main(["validate", str(out), "--protocol", "strict", "--device", "cpu"]) == 0
    assert "strict protocol" in " ".join(capsys.readouterr().out.split())
    assert main(["validate", str(out), "--contacts", "newton", "--device", "cpu"]) == 0  # Newton's pipeline, said and recorded
    assert f"newton contacts (a collision pass every {DEFAULT_VALIDATION.lift.substeps} substeps" in " ".join(capsys.readouterr().out.split())
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_contacts"].tolist() == ["newton"]
    assert list(Usd.Stage.Open(str(out)).GetPrimAtPath(GRASPS_PATH).GetAttribute("bimanwarp:valid:contacts").Get()) == ["newton"]
    assert main(["validate", str(out.with_suffix(".npz")), "--noslip", "10", "--device", "cpu"]) == 0  # noslip: said and recorded
    assert "noslip 10 (no friction creep" in " ".join(capsys.readouterr().out.split())
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_noslip"].tolist() == [10] and z["valid_contacts"].tolist() == ["mujoco"]
    assert main(["validate", str(out), "--noslip", "-1", "--device", "cpu"]) == 2
    assert main(["validate", str(out), "--damping", "drive", "--device", "cpu"]) == 0  # the old drives: said and recorded
    assert "Kd inside the drives" in " ".join(capsys.readouterr().out.split())
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_damping"].tolist() == ["drive"]
    assert list(Usd.Stage.Open(str(out)).GetPrimAtPath(GRASPS_PATH).GetAttribute("bimanwarp:valid:damping").Get()) == ["drive"]
    assert main(["validate", str(out), "--substeps", "8", "--contacts", "newton", "--device", "cpu"]) == 0  # the old time step
    said = " ".join(capsys.readouterr().out.split())
    assert "x 8 substeps" in said and "a collision pass every 8 substeps" in said  # said; Newton's pass once per control step
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_substeps"].tolist() == [8] and z["valid_collide_every"].tolist() == [8]
    assert list(Usd.Stage.Open(str(out)).GetPrimAtPath(GRASPS_PATH).GetAttribute("bimanwarp:valid:substeps").Get()) == [8]
    assert main(["validate", str(out), "--collide-every", "1", "--device", "cpu"]) == 0  # every substep (before 2026-12-24)
    assert "MuJoCo-Warp contacts (a collision pass every substep)" in " ".join(capsys.readouterr().out.split())
    assert list(Usd.Stage.Open(str(out)).GetPrimAtPath(GRASPS_PATH).GetAttribute("bimanwarp:valid:collide_every").Get()) == [1]
    assert main(["validate", str(out), "--substeps", "0", "--device", "cpu"]) == 2
    assert main(["validate", str(out), "--screen-substeps", "8", "--device", "cpu"]) == 0  # the screen: said and recorded
    assert "screened at 8 substeps (flagged trials re-run at 16)" in " ".join(capsys.readouterr().out.split())
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_screen_substeps"].tolist() == [8] and z["valid_substeps"].tolist() == [16]
    assert main(["validate", str(out), "--screen-substeps", "16", "--device", "cpu"]) == 2  # not fewer than --substeps
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_engine"].tolist() == ["mujoco_warp"]  # what stepped the physics
    assert main(["validate", str(out), "--engine", "mujoco_c", "--device", "cpu"]) == 0  # MuJoCo C: said and recorded
    assert "stepped by MuJoCo C (its contacts every substep)" in " ".join(capsys.readouterr().out.split())
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_engine"].tolist() == ["mujoco_c"] and z["valid_collide_every"].tolist() == [1]
    assert list(Usd.Stage.Open(str(out)).GetPrimAtPath(GRASPS_PATH).GetAttribute("bimanwarp:valid:engine").Get()) == ["mujoco_c"]
    assert main(["validate", str(out), "--engine", "mujoco_c", "--contacts", "newton", "--device", "cpu"]) == 2  # one clear error
    assert main(["validate", str(out), "--workers", "0", "--device", "cpu"]) == 2  # one clear error, no traceback
    assert "workers must be >= 1" in " ".join(capsys.readouterr().err.split())
    # --record N OUT: grasp 0's six trials as time samples (one per control step), the grasp file untouched
    before = out.read_bytes()
    assert main(["validate", str(out), "--record", "0", str(tmp_path / "r.usda"), "--device", "cpu"]) == 0
    rec = Usd.Stage.Open(str(tmp_path / "r.usda"))
    assert (rec.GetStartTimeCode(), rec.GetEndTimeCode(), rec.GetTimeCodesPerSecond()) == (0, short_lift, 60)
    trials = [p for p in rec.Traverse() if p.HasAttribute("bimanwarp:trial")]
    assert len(trials) == 6 and out.read_bytes() == before
    assert main(["validate", str(tmp_path / "missing.usda"), "--device", "cpu"]) == 2
    assert main(["validate", str(out), "--record", "7", str(tmp_path / "r.usda"), "--device", "cpu"]) == 2  # no grasp 7
    assert main(["validate", str(out), "--record", "x", str(tmp_path / "r.usda"), "--device", "cpu"]) == 2
    assert main(["validate", str(out), "--random-rotations", "-1", "--device", "cpu"]) == 2


def test_experiment_cli_arguments(capsys):
    assert main(["experiment", "density", "--grasps-per-object", "0", "--device", "cpu"]) == 2
    assert "--grasps-per-object" in capsys.readouterr().err
    assert main(["experiment", "ddpm"]) == 2  # needs --ckpt and --data
    assert main(["experiment", "diversity"]) == 2  # needs --data
    # the DDPM evaluation's options are refused by the sweeps, which would ignore them
    assert main(["experiment", "baselines", "--oversample", "4", "--select-by", "check", "--device", "cpu"]) == 2
    assert "does not use --oversample, --select-by (they apply to experiment ddpm)" in capsys.readouterr().err


def test_experiment_sweeps_resume_unless_told(monkeypatch, tmp_path):
    """The sweeps resume from OUT/work/ by default; --no-resume reaches them as resume=False."""
    import bimanwarp.experiments as X

    seen = []
    monkeypatch.setattr(X, "run_baselines", lambda *a, **k: seen.append(k) or "| table |")
    out = str(tmp_path / "exp")
    assert main(["experiment", "baselines", "--device", "cpu", "--out", out]) == 0
    assert main(["experiment", "baselines", "--device", "cpu", "--out", out, "--no-resume"]) == 0
    assert [k["resume"] for k in seen] == [True, False] and all(k["out_dir"] == out for k in seen)


def test_synth_energy_options(tmp_path, capsys):
    """--contact-model / --preload / --hard-penetration reach the optimized energy (recorded in
    meta) and bad values end with one error line."""
    from bimanwarp.grasps import GraspSet

    out = tmp_path / "p.usda"
    args = ["synth", "--batch", "1", "--steps", "2", "--device", "cpu", "--out", str(out)]
    assert main(args + ["--contact-model", "point", "--preload", "0", "--hard-penetration", "0"]) == 0
    meta = GraspSet.load_npz(out.with_suffix(".npz")).meta
    cfg = meta["config"]
    assert cfg["energy"]["contact_model"] == "point" and cfg["energy"]["preload"] == 0.0 and cfg["mala"]["hard_penetration"] == 0.0
    assert meta["steps"] == cfg["mala"]["steps"] == 2  # the recorded config is the one run (--steps), not the default's 5,000
    assert main(args + ["--oversample", "2", "--select-by", "fc", "--select-step", "5"]) == 0  # the cut at the end of the 2 steps
    g = GraspSet.load_npz(out.with_suffix(".npz"))
    assert g.meta["selection"]["by"] == "fc" and g.meta["selection"]["at_step"] == 2 and g.meta["config"]["mala"]["select_step"] == 5
    assert main(args) == 0  # the defaults
    cfg = GraspSet.load_npz(out.with_suffix(".npz")).meta["config"]
    assert cfg["energy"]["contact_model"] == "sphere" and cfg["energy"]["preload"] == 0.0005 and cfg["mala"]["hard_penetration"] == 0.0005
    capsys.readouterr()
    for bad in (["--preload", "0.01"], ["--preload", "-0.001"], ["--hard-penetration", "-1"], ["--select-step", "-1"], ["--weight", "fcx=2"],
                ["--weight", "fc"], ["--weight", "fc=-1"], ["--weight", "fc=nan"]):
        assert main(args + bad) == 2
        assert capsys.readouterr().err.count("bimanwarp: error:") == 1


def test_synth_weight_overrides_reach_the_energy(tmp_path):
    """--weight NAME=VALUE (repeatable) changes those weights only, and the total energy of every
    grasp is the sum of its terms under the given weights."""
    from bimanwarp.grasps import GraspSet

    out = tmp_path / "w.usda"
    assert main(["synth", "--batch", "2", "--steps", "2", "--device", "cpu", "--out", str(out), "--weight", "fc=3", "--weight", "pen=200"]) == 0
    g = GraspSet.load_npz(out.with_suffix(".npz"))
    w = g.meta["config"]["energy"]["weights"]
    assert w == {"fc": 3.0, "dis": 100.0, "pen": 200.0, "spen": 10.0, "bimpen": 10.0, "joints": 1.0, "vew": 0.5}
    weight_of = {"fc": "fc", "dis": "dis", "objpen": "pen", "selfpen": "spen", "bimpen": "bimpen", "joint": "joints", "vew": "vew"}
    total = sum(w[weight_of[k]] * np.asarray(v, dtype=np.float64) for k, v in g.terms.items())
    np.testing.assert_allclose(g.energy, total, rtol=1e-4)
    # the terms' own names (the summary table's) name the same weights
    from bimanwarp.cli import WEIGHT_ALIASES, _weight_overrides

    assert _weight_overrides(["objpen=200", "selfpen=5", "joint=2", "fc=3"]) == {"pen": 200.0, "spen": 5.0, "joints": 2.0, "fc": 3.0}
    assert all(weight_of[k] == v for k, v in WEIGHT_ALIASES.items())


def test_squeeze_options_reach_the_protocol():
    """--squeeze-rule / --target-ramp override the protocol's squeeze; a negative ramp is refused."""
    import pytest

    from bimanwarp.cli import _validation_config, build_parser
    from bimanwarp.errors import BimanwarpError

    def cfg(*extra):
        return _validation_config(build_parser().parse_args(["validate", "g.npz", *extra])).lift

    assert (cfg("--protocol", "strict").squeeze_rule, cfg("--protocol", "strict").target_ramp) == ("contact", 0.25)
    assert (cfg().squeeze_rule, cfg().target_ramp) == ("joint", 0.0)
    old = cfg("--protocol", "strict", "--squeeze-rule", "joint", "--target-ramp", "0")
    assert (old.squeeze_rule, old.target_ramp, old.close_fingers) == ("joint", 0.0, 0.1)
    with pytest.raises(BimanwarpError, match="--target-ramp"):
        cfg("--target-ramp", "-1")


def test_contacts_flag_reaches_the_protocol():
    """--contacts newton: Newton's pipeline, one collision pass per control step, the 2 mm gap; default MuJoCo-Warp's."""
    from bimanwarp.cli import _validation_config, build_parser

    def cfg(*extra):
        return _validation_config(build_parser().parse_args(["validate", "g.npz", *extra])).lift

    base, newton = cfg(), cfg("--contacts", "newton", "--protocol", "strict")
    # the default: MuJoCo-Warp's contacts, one pass per control step (collide_every 0), the 2 mm gap
    assert (base.contacts, base.collide_every, base.collision_period, base.contact_gap) == ("mujoco", 0, 16, 0.002)
    assert (newton.contacts, newton.collision_period, newton.contact_gap, newton.force_per_kg) == ("newton", newton.substeps, 0.002, 10.0)
    synth = _validation_config(build_parser().parse_args(["synth", "--validate", "--contacts", "newton"])).lift
    assert synth.contacts == "newton"
    # --substeps: the time step, and one pass per control step follows it (default 16)
    assert base.substeps == 16 and (cfg("--substeps", "8").substeps, cfg("--substeps", "8").collision_period) == (8, 8)
    assert (cfg("--substeps", "8", "--contacts", "newton").collision_period, newton.collision_period) == (8, 16)
    # --collide-every: 1 = every substep (the figures before 2026-12-24), K = every K substeps; checked before any work
    assert (cfg("--collide-every", "1").collision_period, cfg("--collide-every", "4").collision_period) == (1, 4)
    assert cfg("--collide-every", "1").contact_gap == 0.0 and cfg("--collide-every", "4").contact_gap == 0.002  # 1: the old validator
    import pytest

    from bimanwarp.errors import BimanwarpError

    with pytest.raises(BimanwarpError, match="collide_every must be 0"):
        cfg("--collide-every", "3")
    ds = _validation_config(build_parser().parse_args(["dataset", "--validate", "--substeps", "32", "--screen-substeps", "8"])).lift
    # the screen: "auto" by default (5 on CUDA, off on the CPU: validate() resolves it; a dataset hashes it as none)
    assert (ds.substeps, ds.screen_substeps, base.screen_substeps) == (32, 8, -1)
    assert cfg("--deterministic").deterministic and not base.deterministic  # MuJoCo-Warp's determinism: off by default
    assert (base.hessian, cfg("--hessian", "mujoco_warp").hessian, cfg("--hessian", "one_tile").hessian) == ("auto", "mujoco_warp", "one_tile")
    # --workers: validate / synth / sample (CPU processes); not on dataset, whose Ray workers take the cores
    assert build_parser().parse_args(["validate", "g.npz", "--workers", "3"]).workers == 3
    assert build_parser().parse_args(["synth", "--validate", "--workers", "2"]).workers == 2
    with pytest.raises(SystemExit):
        build_parser().parse_args(["dataset", "--validate", "--workers", "2"])
    assert _validation_config(build_parser().parse_args(["synth", "--validate", "--deterministic"])).lift.deterministic
    # a dataset begun before 2026-12-24 goes on under `--collide-every 1`: exactly the validator it was made with
    from dataclasses import replace

    old = _validation_config(build_parser().parse_args(["dataset", "--validate", "--collide-every", "1"])).lift
    assert old == replace(DEFAULT_VALIDATION.lift, collide_every=1, contact_gap=0.0)


def test_record_checks_its_output_before_simulating(tmp_path, monkeypatch, hand_pair):
    import bimanwarp.validate as V
    from tests.grasp_files import write_files

    files = write_files(tmp_path, hand_pair)

    def never(*a, **k):
        raise AssertionError("simulated before the output path was checked")

    monkeypatch.setattr(V, "record_grasp", never)
    assert main(["validate", str(files["validated"]), "--record", "0", str(tmp_path / "rec.txt"), "--device", "cpu"]) == 2


def test_usd_object_choice_and_density_override(tmp_path, monkeypatch):
    import argparse

    import trimesh

    from bimanwarp.cli import _pick_object
    from bimanwarp.usd import write_object_stage

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    p = write_object_stage(tmp_path / "two.usda", [("ball", s.vertices, s.faces, {}), ("bowl", s.vertices, s.faces[s.triangles_center[:, 2] < 0.05], {})])
    args = argparse.Namespace(mesh=None, usd=str(p), diameter=None, density=500.0, object="ball")
    o = _pick_object(args)  # the open bowl beside it is not repaired
    assert (o.name, o.density) == ("ball", 500.0)
    assert main(["inspect", "--usd", str(p), "--device", "cpu"]) == 2  # all objects: the bowl's error, no traceback


def test_synth_refuses_bad_values_and_outputs_before_any_work(tmp_path, monkeypatch, capsys):
    import bimanwarp.optimize as O
    from bimanwarp.assets import demo_scene_path

    def never(*a, **k):
        raise AssertionError("synthesized before the arguments were checked")

    monkeypatch.setattr(O, "synthesize", never)
    (tmp_path / "dir.usda").mkdir()
    scene = tmp_path / "scene.usda"
    scene.write_bytes(demo_scene_path().read_bytes())
    base = ["synth", "--batch", "1", "--steps", "1", "--device", "cpu"]
    for extra, msg in ((["--seed", "-1"], "--seed"), (["--oversample", "inf"], "--oversample"), (["--report-every", "0"], "--report-every"),
                       (["--weight", "pen=1e39"], "--weight"), (["--out", str(tmp_path / "dir.usda")], "is a folder"),
                       (["--usd", str(scene), "--out", str(scene)], "is an input"),
                       (["--out", str(tmp_path / "g.usda"), "--plot", str(tmp_path / "dir.usda")], "is a folder"),
                       # synth --validate: the validation flags too, before the synthesis (not after minutes of it)
                       (["--validate", "--friction", "-1"], "--friction must be >= 0"), (["--validate", "--noslip", "-1"], "--noslip must be in [0, 1000]"),
                       (["--validate", "--random-rotations", "-1"], "--random-rotations"), (["--validate", "--density", "0"], "density must be positive"),
                       (["--validate", "--protocol", "strict", "--target-ramp", "-1"], "--target-ramp must be >= 0"),
                       # --mesh takes one mesh file: a folder or a USD stage is named as such, with the flag that reads it
                       (["--mesh", str(tmp_path)], "is a folder; give one mesh file (a folder of meshes: bimanwarp dataset --objects"),
                       (["--mesh", str(scene)], f"is a USD stage, not a mesh file; read its objects with --usd {scene}")):
        assert main(base + extra) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (extra, err)
    assert scene.read_bytes() == demo_scene_path().read_bytes()
    assert not (tmp_path / "grasps.usda").exists() and not (tmp_path / "grasps.npz").exists()


def test_validate_refuses_a_file_that_is_no_grasp_file(tmp_path, capsys):
    import trimesh

    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.2, 0.2, 0.2)).export(mesh)
    assert main(["validate", str(mesh)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected a grasp stage (.usda, .usdc, .usd) or a grasp .npz" in err[0] and "synth --mesh" in err[0]


def test_ctrl_c_ends_with_one_line(monkeypatch, capsys):
    """Ctrl-C (KeyboardInterrupt) anywhere in a command: one line on stderr, exit code 130, no traceback;
    the resumable commands say they resume."""
    import bimanwarp.cli as C

    def interrupted(args):
        raise KeyboardInterrupt

    for cmd, name, argv, resumes in ((C, "cmd_info", ["info"], False), (C, "cmd_dataset", ["dataset", "--out", "x"], True)):
        monkeypatch.setattr(cmd, name, interrupted)
        assert main(argv) == 130
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("bimanwarp: interrupted") and ("run the same command again to resume" in err[0]) == resumes, err


def test_inspect_picks_one_prim_of_a_stage(tmp_path, capsys):
    """inspect --object NAME loads that prim alone, as synth does: a bad prim elsewhere does not stop it."""
    import trimesh
    from pxr import Sdf, Usd, UsdGeom

    stage_path = tmp_path / "two.usda"
    st = Usd.Stage.CreateNew(str(stage_path))
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    for name, mesh in (("good", trimesh.creation.box((0.2, 0.15, 0.25))), ("bad", trimesh.creation.box((0.2, 0.2, 0.2)))):
        m = UsdGeom.Mesh.Define(st, f"/World/{name}")
        v = np.asarray(mesh.vertices, float)
        if name == "bad":
            v[0, 0] = np.nan
        m.CreatePointsAttr([tuple(p) for p in v])
        m.CreateFaceVertexCountsAttr([3] * len(mesh.faces))
        m.CreateFaceVertexIndicesAttr([int(i) for i in mesh.faces.ravel()])
        m.GetPrim().CreateAttribute("bimanwarp:object", Sdf.ValueTypeNames.Bool).Set(True)
    st.GetRootLayer().Save()
    assert main(["inspect", "--usd", str(stage_path), "--batch", "4", "--device", "cpu"]) == 2
    assert "NaN" in capsys.readouterr().err
    assert main(["inspect", "--usd", str(stage_path), "--object", "good", "--batch", "4", "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "good" in out and "bad" not in out


def test_validate_settings_follow_the_file_and_never_mix_files(tmp_path, hand_pair, capsys):
    from dataclasses import replace as dc_replace

    from bimanwarp.cli import _validation_config, build_parser
    from bimanwarp.grasps import GraspSet
    from bimanwarp.validate import trial_directions
    from tests.grasp_files import box_grasps

    g = box_grasps(hand_pair)
    obj = dc_replace(g.object_model(), density=1000.0)
    args = build_parser().parse_args(["validate", "g.usda"])
    assert _validation_config(args, obj).lift.density == 1000.0  # the file's object, as synth --validate used
    args = build_parser().parse_args(["validate", "g.usda", "--density", "700"])
    assert _validation_config(args, obj).lift.density == 700.0
    synth = build_parser().parse_args(["synth", "--seed", "3", "--validate", "--random-rotations", "2"])
    again = build_parser().parse_args(["validate", "g.usda", "--seed", "3", "--random-rotations", "2"])
    assert _validation_config(synth, obj).lift.directions == _validation_config(again, obj).lift.directions
    assert _validation_config(again, obj).lift.directions[6:] == tuple(tuple(float(x) for x in d) for d in trial_directions(2, seed=3))[6:]
    # --record OUT must not be the grasp file it reads
    from bimanwarp.usd import write_grasps

    usd = write_grasps(tmp_path / "g.usda", g, hands=hand_pair)
    assert main(["validate", str(usd), "--record", "0", str(usd), "--device", "cpu"]) == 2
    assert "is an input" in capsys.readouterr().err
    # g.usda beside a g.npz of other grasps (g.usdc's): the npz is left alone
    GraspSet.save_npz(g.select([0]), tmp_path / "g.npz")
    before = (tmp_path / "g.npz").read_bytes()
    from bimanwarp import cli

    class Res:
        def summary(self):
            return {"seconds": 0.0, "device": "cpu", "success": 0, "success_rate": 0.0, "failures": {}, "held_rate": 0.0,
                    "trial_success_rate": [0.0] * 6}

        def as_arrays(self):
            return {"valid_success": np.zeros(len(g), bool)}

    import bimanwarp.validate as V

    orig = V.validate
    V.validate = lambda *a, **k: Res()
    try:
        cli._run_validation(cli._console(), obj, g, build_parser().parse_args(["validate", str(usd)]), usd, tmp_path / "g.npz")
    finally:
        V.validate = orig
    assert (tmp_path / "g.npz").read_bytes() == before
    assert "holds other grasps" in " ".join(capsys.readouterr().out.split())


def test_bad_flags_and_outputs_are_refused_before_any_work(tmp_path, capsys):
    """A new user's walkthrough (inspect / validate / dataset / render / experiment): each bad value,
    ignored flag or unusable output path gives one error line and exit 2, before any work."""
    f = tmp_path / "file.txt"
    f.write_text("x")
    (tmp_path / "dir.png").mkdir()
    ds = tmp_path / "ds"  # a dataset folder's shard: validating it in place would break its manifest's sha256
    (ds / "shards").mkdir(parents=True)
    (ds / "manifest.json").write_text("{}")
    (ds / "shards" / "basin_000.npz").write_bytes(b"")
    cases = [
        (["inspect", "--batch", "0", "--device", "cpu"], "--batch must be at least 1"),
        (["inspect", "--seed", "-1", "--device", "cpu"], "--seed must be in"),
        (["inspect", "--usd", str(tmp_path), "--device", "cpu"], "is a folder, not a USD file"),
        (["inspect", "--density", "inf", "--device", "cpu"], "--density must be positive, got inf"),  # the flag, not the prim
        (["inspect", "--diameter", "-1", "--device", "cpu"], "--diameter must be positive, got -1.0"),
        (["dataset", "--objects", "library:-1", "--device", "cpu", "--out", str(tmp_path / "x1")], "library:N needs N >= 1"),
        (["validate", str(tmp_path / "g.usda"), "--seed", "-4", "--random-rotations", "1", "--device", "cpu"], "--seed must be in"),
        (["validate", str(ds / "shards" / "basin_000.npz"), "--device", "cpu"], "a shard of the dataset"),
        (["dataset", "--objects", "library:2", "--steps", "-5", "--device", "cpu", "--out", str(tmp_path / "x1")], "--steps must be >= 0"),
        (["dataset", "--objects", "library:2", "--batch", "0", "--device", "cpu", "--out", str(tmp_path / "x1")], "--batch must be at least 1"),
        (["dataset", "--objects", "library:2", "--device", "cpu", "--out", str(f)], "is a file; give a folder"),
        (["dataset", "--objects", "library:2", "--device", "cpu", "--out", str(tmp_path / "x1"), "--names", "a"], "does not use --names"),
        (["dataset", "export", str(ds), "--usd", "--out", str(f)], "is a file; give a folder"),
        (["dataset", "export", str(ds), "--usd", "--names", ""], "--names names no object"),
        (["dataset", "export", str(ds), "--usd", "--validate", "--steps", "9"], "dataset export does not use --steps, --validate"),
        (["dataset", "pack", str(ds), str(tmp_path / "dir.png")], "is a folder; give a file name"),
        (["experiment", "diversity", "--data", str(ds), "--out", str(f)], "is a file; give a folder"),
        (["experiment", "diversity", "--data", str(ds), "--objects", "library:9"], "experiment diversity does not use --objects (they apply to "
                                                                               "experiment density / experiment friction"),
        (["experiment", "ddpm", "--successful"], "does not use --successful (they apply to experiment diversity)"),
        (["render", str(tmp_path / "g.usda"), "--out", str(tmp_path / "dir.png")], "is a folder; give a file name"),
        (["render", str(tmp_path / "g.usda"), "--grasps", ""], "--grasps names no grasp index"),
        (["render", str(tmp_path / "g.usda"), "--grasps", "1", "--n", "2"], "give one of them"),
        (["view", str(tmp_path / "g.usda"), "--host", "999.1.1.1"], "--host 999.1.1.1: not an address"),
    ]
    capsys.readouterr()
    for argv, msg in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("bimanwarp: error:") == 1 and msg in " ".join(err.split()), (argv, err)
    assert not (tmp_path / "x1").exists()  # refused before the dataset folder (and its lock) was made
    assert (ds / "shards" / "basin_000.npz").read_bytes() == b""
