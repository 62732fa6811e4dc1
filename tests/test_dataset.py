"""The dataset pipeline: shards, manifest, resume after a kill, corruption, pack/export; the entropy metric (Warp CPU)."""

import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

from bimanwarp import dataset as D
from bimanwarp.errors import BimanwarpError
from bimanwarp.library import CACHE_ENV

SOURCE, N, STEPS, SEED = "library:3", 2, 5, 0
NAMES = ["basin_000", "tub_000", "crate_000"]
REPO = Path(__file__).resolve().parents[1]


def toy_validate(obj, grasps):
    """A stand-in for the lift test: per-grasp arrays of the right length."""
    n = len(grasps)
    return {"success": grasps.energy < np.median(grasps.energy) + 1e-6, "lift_height": np.linspace(0, 1, n),
            "valid_reason": np.array(["ok", "slipped"] * n)[:n], "displacement": np.zeros((n, 6), np.float32)}


toy_validate.protocol = {"name": "toy"}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path_factory.getbasetemp() / "objcache"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: the grasps every resumed run must end with."""
    out = tmp_path_factory.mktemp("reference")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(tmp_path_factory.getbasetemp() / "objcache"))
        events = []
        s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu", progress=events.append)
    assert s.done == NAMES and not s.skipped and s.grasps == len(NAMES) * N
    assert [e.event for e in events] == ["start", "done", "done", "done"]
    assert events[-1].objects_done == 3 and events[-1].grasps_done == 6 and events[-1].grasps_per_s > 0
    assert events[-1].success_rate is None and events[-1].clean_rate is not None
    return out


def _shard_bytes(out):
    return {p.stem: p.read_bytes() for p in sorted((Path(out) / "shards").glob("*.npz"))}


def _same_as_reference(out, reference):
    ref = D.read_manifest(reference)["objects"]
    got = D.read_manifest(out)["objects"]
    assert sorted(got) == sorted(ref) == sorted(NAMES)
    for n in NAMES:
        for k in ("shard_sha256", "grasps", "content_hash", "config_hash", "seed"):
            assert got[n][k] == ref[n][k], (n, k)
    assert _shard_bytes(out) == _shard_bytes(reference)  # byte-identical shards, nothing else in shards/
    assert all(p is None for p in D.verify_dataset(out).values())
    poses = np.concatenate([s.grasps.pose for s in D.iter_shards(out)])
    assert len(poses) == len(NAMES) * N and len(np.unique(poses, axis=0)) == len(poses)  # none lost, none twice


def test_shards_and_manifest(reference):
    m = json.loads((reference / "manifest.json").read_text())
    assert m["format"] == "bimanwarp.dataset/1" and list(m["configs"]) == [m["objects"]["basin_000"]["config_hash"]]
    rec = m["objects"]["tub_000"]
    assert rec["shard"] == "shards/tub_000.npz" and rec["grasps"] == rec["requested"] == N and rec["device"] == "cpu"
    assert rec["diameter"] == pytest.approx(0.3, rel=1e-6) and rec["validated"] == 0 and rec["success"] is None
    sh = D.load_shard(reference / rec["shard"])
    assert sh.name == "tub_000" and len(sh.grasps) == N and sh.config_hash == rec["config_hash"]
    assert sh.diameter == pytest.approx(0.3, rel=1e-6) and sh.clean.shape == (N,) and sh.validation == {}
    assert sh.success.dtype == bool and sh.success.shape == (N,) and not sh.success.any()  # unvalidated: no success
    assert sh.grasps.meta["dataset"]["object_seed"] == D.object_seed(SEED, "tub_000") == rec["seed"]
    from bimanwarp.grasps import GraspSet

    assert GraspSet.load_npz(reference / rec["shard"]).equals(sh.grasps)  # a shard is a GraspSet file
    # a second run has nothing to do
    s = D.run_dataset(SOURCE, N, reference, steps=STEPS, seed=SEED, device="cpu")
    assert s.skipped == NAMES and not s.done and s.grasps == 6


def test_seeds_do_not_depend_on_order_or_company(tmp_path, reference):
    s = D.run_dataset("library:crate_000,basin_000", N, tmp_path, steps=STEPS, seed=SEED, device="cpu")
    assert s.done == ["crate_000", "basin_000"]
    got, ref = _shard_bytes(tmp_path), _shard_bytes(reference)
    assert got == {k: ref[k] for k in got}
    from bimanwarp.library import make_library_object

    s = D.run_dataset([make_library_object("tub_000")], N, tmp_path / "models", steps=STEPS, seed=SEED, device="cpu")
    assert s.done == ["tub_000"] and _shard_bytes(tmp_path / "models") == {"tub_000": ref["tub_000"]}  # ObjectModels work too
    assert D.object_seed(0, "a") != D.object_seed(1, "a") != D.object_seed(0, "b")
    assert [b for b, _ in D.batch_seeds(0, "a", 10, 4)] == [4, 4, 2]
    assert len({s for _, s in D.batch_seeds(0, "a", 10, 4)}) == 3


def test_killed_run_resumes_with_exactly_the_expected_grasps(tmp_path, reference):
    out = tmp_path / "ds"
    flag = tmp_path / "first_done"
    code = f"""
import time, pathlib
from bimanwarp.dataset import run_dataset
def progress(p):
    if p.event == "done":
        pathlib.Path({str(flag)!r}).write_text(p.name)
        time.sleep(300)  # killed here, after the first shard and its manifest entry
run_dataset({SOURCE!r}, {N}, {str(out)!r}, steps={STEPS}, seed={SEED}, device="cpu", progress=progress)
"""
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        t0 = time.time()
        while not flag.exists():
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.time() - t0 < 150, "the dataset subprocess did not finish its first object"
            time.sleep(0.1)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert D.read_manifest(out)["objects"].keys() == {"basin_000"}
    # what a writer killed mid-shard leaves: a temp file, never read, removed on resume
    stale = out / "shards" / f".tub_000.npz.tmp-{socket.gethostname()}-{proc.pid}-abcd1234"
    stale.write_bytes(b"PK\x03\x04 half a zip")
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")
    assert s.skipped == ["basin_000"] and s.done == ["tub_000", "crate_000"] and not s.redone
    assert not stale.exists()
    _same_as_reference(out, reference)


def test_corrupted_and_partial_shards_are_redone(tmp_path, reference):
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    shards = out / "shards"
    data = (shards / "basin_000.npz").read_bytes()
    (shards / "basin_000.npz").write_bytes(data[: len(data) // 2])  # truncated
    (shards / "tub_000.npz").write_bytes(os.urandom(2000))  # garbage
    m = D.read_manifest(out)
    del m["objects"]["crate_000"]  # written, but the run died before its manifest entry
    D.write_manifest(out, m)
    for n in ("basin_000", "tub_000"):
        with pytest.raises(BimanwarpError):
            D.load_shard(shards / f"{n}.npz")
    problems = D.verify_dataset(out)
    assert problems["basin_000"].startswith("shard corrupt") and problems["tub_000"].startswith("shard corrupt")
    assert problems["crate_000"] == "no manifest entry"
    with pytest.raises(BimanwarpError, match="cannot pack"):
        D.pack(out, tmp_path / "bad.tar")
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")
    assert s.redone == {"basin_000": "shard corrupt (sha256 mismatch)", "tub_000": "shard corrupt (sha256 mismatch)",
                        "crate_000": "no manifest entry"}
    assert s.done == NAMES
    _same_as_reference(out, reference)
    # a missing shard and a damaged manifest
    (shards / "tub_000.npz").unlink()
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")
    assert s.redone == {"tub_000": "shard missing"} and s.skipped == ["basin_000", "crate_000"]
    (out / "manifest.json").write_text('{"format": "bimanwarp.dataset/1", "objects": {"basin_0')
    with pytest.raises(BimanwarpError, match="unreadable manifest"):
        D.verify_dataset(out)  # readers never move it
    with pytest.warns(UserWarning, match="unreadable manifest"):
        s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")
    assert s.done == NAMES and list(out.glob("manifest.json.corrupt-*"))
    _same_as_reference(out, reference)


def test_exception_mid_run_then_config_change(tmp_path, reference):
    out = tmp_path / "ds"

    def stop_after_two(p):
        if p.event == "done" and p.objects_done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu", progress=stop_after_two)
    assert sorted(D.read_manifest(out)["objects"]) == ["basin_000", "tub_000"]
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")
    assert s.skipped == ["basin_000", "tub_000"] and s.done == ["crate_000"]
    _same_as_reference(out, reference)
    # another protocol (here: a validator) redoes everything, and records both configs
    events = []
    s = D.run_dataset("library:basin_000", N, out, steps=STEPS, seed=SEED, device="cpu", validate_fn=toy_validate, progress=events.append)
    assert s.redone == {"basin_000": "config changed"} and s.success_rate == 0.5
    assert events[-1].success_rate == 0.5
    m = D.read_manifest(out)
    assert len(m["configs"]) == 2 and m["objects"]["basin_000"]["success"] == 1 and m["objects"]["basin_000"]["validated"] == N
    sh = D.load_shard(out / "shards" / "basin_000.npz")
    assert set(sh.validation) == {"success", "lift_height", "reason", "displacement"} and sh.validation["success"].dtype == bool
    assert sh.validation["reason"].tolist() == ["ok", "slipped"] and sh.validation["displacement"].shape == (N, 6)
    assert sh.success.tolist() == [True, False]
    from pxr import Usd

    path, = D.export_usd(out, ["basin_000"])
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath("/World/grasps")
    assert list(prim.GetAttribute("bimanwarp:valid:reason").Get()) == ["ok", "slipped"]
    assert tuple(prim.GetAttribute("bimanwarp:valid:displacementShape").Get()) == (N, 6)
    assert list(prim.GetAttribute("bimanwarp:valid:success").Get()) == sh.validation["success"].tolist()
    assert np.array_equal(sh.grasps.pose, D.load_shard(reference / "shards" / "basin_000.npz").grasps.pose)


def test_batches_validation_errors_and_failures(tmp_path):
    from bimanwarp.library import library_mesh
    import trimesh

    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.Trimesh(*library_mesh("ring_000")).export(folder / "ring.stl")
    (folder / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")  # an open surface
    s = D.run_dataset(folder, 3, tmp_path / "ds", steps=2, seed=1, device="cpu", batch_size=2, diameter=0.3)
    assert s.done == ["ring"] and list(s.failed) == ["broken"] and "broken" in s.failed["broken"]
    m = D.read_manifest(tmp_path / "ds")
    assert m["objects"]["ring"]["grasps"] == 3 and "broken" in m["failed"]
    sh = D.load_shard(tmp_path / "ds" / "shards" / "ring.npz")
    assert [b["batch"] for b in sh.grasps.meta["dataset"]["batches"]] == [2, 1] and len(sh.grasps) == 3

    def bad_validate(obj, grasps):
        return {"success": np.ones(len(grasps) + 1, bool)}

    with pytest.raises(BimanwarpError, match="per-grasp|B="):
        D.run_dataset(folder / "ring.stl", 2, tmp_path / "ds2", steps=1, device="cpu", validate_fn=bad_validate, diameter=0.3)
    with pytest.raises(BimanwarpError):
        D.run_dataset(SOURCE, 0, tmp_path / "ds3", steps=1, device="cpu")
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text('{"something": "else"}')
    with pytest.raises(BimanwarpError, match="not a bimanwarp dataset manifest"):
        D.run_dataset(SOURCE, 1, other, steps=1, device="cpu")
    assert (other / "manifest.json").read_text() == '{"something": "else"}'



def test_pack_and_export(tmp_path, reference):
    tar = D.pack(reference, tmp_path / "ds.tar")
    with tarfile.open(tar) as tf:
        names = sorted(tf.getnames())
        top = reference.resolve().name
        assert names == sorted([f"{top}/manifest.json"] + [f"{top}/shards/{n}.npz" for n in NAMES])
        tf.extractall(tmp_path / "x", **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    assert all(p is None for p in D.verify_dataset(tmp_path / "x" / top).values())
    assert not list(tmp_path.glob(".*tmp*"))
    from bimanwarp.usd import check_usd, read_grasps

    paths = D.export_usd(reference, ["tub_000"], tmp_path / "usd", max_grasps=1)
    assert [p.name for p in paths] == ["tub_000.usda"]
    g = read_grasps(paths[0])
    sh = D.load_shard(reference / "shards" / "tub_000.npz")
    assert g.equals(sh.grasps.select([0]), mesh_atol=1e-6)
    assert check_usd(paths[0]) == []
    with pytest.raises(BimanwarpError, match="no finished object"):
        D.export_usd(reference, ["nope"], tmp_path / "usd")
    (tmp_path / "loose").mkdir()  # shards without a manifest (not a dataset folder): said so, not "finished: none"
    with pytest.raises(BimanwarpError, match=r"not a dataset folder \(no manifest\.json: not a `bimanwarp dataset --out` folder"):
        list(D.iter_shards(tmp_path / "loose", ["tub_000"]))
    for bad in (0, -1):  # not "nothing" or "all but the last"
        with pytest.raises(BimanwarpError, match="max-grasps must be at least 1"):
            D.export_usd(reference, ["tub_000"], tmp_path / "usd", max_grasps=bad)
    line = D.format_progress(D.DatasetProgress("done", "a", 2, 3, 1, 0, 4, 2, 1.5, 0.25, 0.5, 1.0))
    assert line == "2/3 objects (1 skipped) | 4 grasps | 1.5 grasps/s | clean 25.0% | success 50.0%"


def _subset(reference, dest, names, failed=None):
    """A copy of the reference dataset that holds only ``names`` (as if built with those objects)."""
    shutil.copytree(reference, dest)
    m = D.read_manifest(dest)
    for n in NAMES:
        if n not in names:
            del m["objects"][n]
            (dest / "shards" / f"{n}.npz").unlink()
    m["failed"] = dict(failed or {})
    D.write_manifest(dest, m)
    return dest


def test_parts_side_by_side_then_merge_equal_one_run(tmp_path, reference):
    """--part K/N: N runs over disjoint shares of the objects; merged, they are the single run."""
    from bimanwarp.library import list_objects

    entries = list_objects(SOURCE)
    shares = [[e.name for e in D.select_part(entries, f"{k}/2")] for k in range(2)]
    assert sorted(shares[0] + shares[1]) == sorted(NAMES) and not set(shares[0]) & set(shares[1])
    assert shares[0] == [e.name for e in entries][0::2]
    for k in range(2):
        s = D.run_dataset(SOURCE, N, tmp_path / f"p{k}", steps=STEPS, seed=SEED, device="cpu", part=(k, 2))
        assert s.done == shares[k]
    D.merge([tmp_path / "p0", tmp_path / "p1"], tmp_path / "all")
    _same_as_reference(tmp_path / "all", reference)
    for bad in ("2/2", "1", "a/b", (0, 0)):
        with pytest.raises(BimanwarpError, match="part"):
            D.select_part(entries, bad)
    from bimanwarp.cli import main

    assert main(["dataset", "--objects", SOURCE, "--part", "3/2", "--out", str(tmp_path / "bad"), "--device", "cpu"]) == 2


def test_merge_folders_and_archives(tmp_path, reference):
    from bimanwarp.cli import main

    a = _subset(reference, tmp_path / "a", ["basin_000", "tub_000"], failed={"crate_000": "boom", "ring_000": "kernel error"})
    b = _subset(reference, tmp_path / "b", ["tub_000", "crate_000"])
    b_tar = D.pack(b, tmp_path / "b.tar.gz")
    out = tmp_path / "merged"
    s = D.merge([a, b_tar], out)
    assert sorted(s.added) == sorted(NAMES) and s.same == ["tub_000"] and s.failed == ["ring_000"]
    _same_as_reference(out, reference)  # byte-identical shards, hashes and seeds, none lost or twice
    assert D.read_manifest(out)["configs"] == D.read_manifest(reference)["configs"]
    assert D.read_manifest(out)["failed"] == {"ring_000": "kernel error"}  # crate_000 was finished by b
    manifest = (out / "manifest.json").read_bytes()
    s2 = D.merge([a, b], out)  # a rerun adds nothing
    assert s2.added == [] and sorted(s2.same) == sorted(["basin_000", "tub_000", "tub_000", "crate_000"])
    assert json.loads((out / "manifest.json").read_bytes())["objects"] == json.loads(manifest)["objects"]
    assert main(["dataset", "merge", str(a), str(b), "--out", str(tmp_path / "cli")]) == 0
    _same_as_reference(tmp_path / "cli", reference)
    assert main(["dataset", "merge", str(a)]) == 2  # no --out: usage error, not a traceback

    # the same name with another shard: refused, and nothing written
    c = _subset(reference, tmp_path / "c", ["tub_000"])
    (c / "shards" / "tub_000.npz").write_bytes((reference / "shards" / "crate_000.npz").read_bytes())
    mc = D.read_manifest(c)
    mc["objects"]["tub_000"]["shard_sha256"] = D.sha256_file(c / "shards" / "tub_000.npz")
    D.write_manifest(c, mc)
    with pytest.raises(BimanwarpError, match="'tub_000' is in .* with different shards"):
        D.merge([a, c], tmp_path / "conflict")
    assert not (tmp_path / "conflict").exists()
    # a corrupt source shard: refused before anything is copied
    (b / "shards" / "crate_000.npz").write_bytes(b"garbage")
    with pytest.raises(BimanwarpError, match=r"bad shards: crate_000 \(shard corrupt"):
        D.merge([a, b], tmp_path / "corrupt")
    assert not (tmp_path / "corrupt").exists()
    with pytest.raises(BimanwarpError, match="is the destination itself"):
        D.merge([out], out)
    evil = tmp_path / "evil.tar"
    with tarfile.open(evil, "w") as tf:
        info = tarfile.TarInfo("../outside.txt")
        info.size = 1
        tf.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(BimanwarpError, match="evil.tar: (cannot unpack|unsafe archive member)"):
        D.merge([evil], tmp_path / "e")
    assert not (tmp_path.parent / "outside.txt").exists()
    (tmp_path / "junk.txt").write_text("x")
    with pytest.raises(BimanwarpError, match="neither a dataset folder nor a tar archive"):
        D.merge([tmp_path / "junk.txt"], tmp_path / "j")


# ----------------------------------------------------------------------------- entropy
def test_joint_entropy_known_distributions():
    from bimanwarp.experiments import diversity, grasp_joints, joint_entropy

    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 1.5, 3.0])
    centres = lo + (np.arange(100)[:, None] + 0.5) / 100 * (hi - lo)  # (100, 3): one sample per bin
    h, s = joint_entropy(np.repeat(centres, 7, axis=0), lo, hi)
    assert h == pytest.approx(np.log(100), abs=1e-12) and s == pytest.approx(0, abs=1e-12)
    h, s = joint_entropy(np.full((50, 3), 0.5), lo, hi)  # constant
    assert h == 0 and s == 0
    q = np.c_[np.repeat(centres[:, 0], 3), np.full(300, 0.3), np.repeat(centres[:50, 2], 6)]  # 100, 1 and 50 bins
    h, s = joint_entropy(q, lo, hi)
    ent = np.array([np.log(100), 0.0, np.log(50)])
    assert h == pytest.approx(ent.mean()) and s == pytest.approx(ent.std())
    assert joint_entropy(np.array([[5.0], [-5.0], [1.0]]), [-1.0], [1.0], bins=2) == pytest.approx((-(2 / 3) * np.log(2 / 3) - (1 / 3) * np.log(1 / 3), 0))
    rng = np.random.default_rng(0)
    from bimanwarp.assets import load_hand_spec

    spec = load_hand_spec()
    pose = np.zeros((20000, 62), np.float32)
    pose[:, 9:31] = rng.uniform(spec.joint_lower, spec.joint_upper, (20000, 22))
    pose[:, 40:62] = rng.uniform(spec.joint_lower, spec.joint_upper, (20000, 22))
    assert grasp_joints(pose).shape == (20000, 44)
    h, s = diversity(pose)
    assert np.log(100) - 0.01 < h < np.log(100) and s < 0.005
    with pytest.raises(BimanwarpError):
        joint_entropy(np.zeros((0, 3)), lo, hi)


def test_a_failed_run_keeps_the_finished_objects(tmp_path, reference):
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu", density=-1.0)  # a bad option: every object fails
    assert sorted(s.failed) == sorted(NAMES) and not s.done
    m = D.read_manifest(out)
    assert sorted(m["objects"]) == sorted(NAMES) and sorted(m["failed"]) == sorted(NAMES)  # the finished shards stay
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")  # the corrected command redoes nothing
    assert s.skipped == NAMES and not s.done and not D.read_manifest(out)["failed"]
    _same_as_reference(out, reference)


def test_one_writer_per_folder(tmp_path, reference, monkeypatch):
    out = tmp_path / "ds"
    with D.dataset_lock(out):  # another process writing it
        with pytest.raises(BimanwarpError, match=r"pid \d+ on .* is writing this dataset.*own --out"):
            D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu")
        with pytest.raises(BimanwarpError, match="is writing this dataset"):
            D.merge([reference], out)
    assert not (out / "manifest.json").exists()
    D.merge([reference], out)  # released: the folder is free again
    assert sorted(D.read_manifest(out)["objects"]) == sorted(NAMES)
    (tmp_path / "file").write_text("x")
    with pytest.raises(BimanwarpError, match="not a folder"):
        D.run_dataset(SOURCE, N, tmp_path / "file", steps=STEPS, device="cpu")
    monkeypatch.chdir(tmp_path)  # out_dir left at its default ("dataset") is locked too
    with D.dataset_lock("dataset"):
        with pytest.raises(BimanwarpError, match="is writing this dataset"):
            D.run_dataset(SOURCE, N, steps=STEPS, device="cpu")


def test_a_bad_prim_fails_its_object_only(tmp_path):
    import trimesh

    from bimanwarp.usd import write_object_stage

    s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    v = s.vertices.copy()
    v[0] = np.nan
    stage = write_object_stage(tmp_path / "scene.usda", [("good", s.vertices, s.faces, {}), ("bad", v, s.faces, {})])
    r = D.run_dataset(stage, 1, tmp_path / "ds", steps=1, seed=0, device="cpu")
    assert r.done == ["good"] and list(r.failed) == ["bad"] and "NaN" in r.failed["bad"]


def test_manifest_entries_stay_inside_the_folder(tmp_path, reference):
    from bimanwarp.objects import make_object

    bad = tmp_path / "bad"
    shutil.copytree(reference, bad)
    m = json.loads((bad / "manifest.json").read_text())
    m["objects"]["../../escaped"] = m["objects"].pop("tub_000")
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BimanwarpError, match="not a dataset object"):
        D.read_manifest(bad)
    with pytest.raises(BimanwarpError, match="not a dataset object"):
        D.merge([bad], tmp_path / "dest")
    assert not list(tmp_path.glob("*.npz")) and not (tmp_path / "escaped.npz").exists()
    import trimesh

    b = trimesh.creation.box((0.2, 0.1, 0.1))
    with pytest.raises(BimanwarpError, match="file-safe"):
        D.run_dataset([make_object(b.vertices, b.faces, name="../x")], 1, tmp_path / "ds", steps=1, device="cpu")


def _flip_member(path, member):
    """XOR bytes in the middle of a zip member's compressed data (a bad disk block)."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    raw = bytearray(Path(path).read_bytes())
    n_name, n_extra = int.from_bytes(raw[info.header_offset + 26: info.header_offset + 28], "little"), \
        int.from_bytes(raw[info.header_offset + 28: info.header_offset + 30], "little")
    start = info.header_offset + 30 + n_name + n_extra
    for i in range(start + 4, start + 12):
        raw[i] ^= 0xFF
    Path(path).write_bytes(bytes(raw))


def test_flipped_bits_are_errors_or_rebuilds(tmp_path, reference, monkeypatch):
    import zipfile

    from bimanwarp.library import list_objects

    shard = tmp_path / "s.npz"
    shutil.copy(reference / "shards" / "tub_000.npz", shard)
    member = max(zipfile.ZipFile(shard).infolist(), key=lambda i: i.compress_size).filename
    _flip_member(shard, member)
    with pytest.raises(BimanwarpError, match="not a readable"):
        D.load_shard(shard)
    cache = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(cache))
    (e,) = list_objects("library:tub_000")
    first = e.load()
    (entry,) = list((cache / "objects").glob("*.npz"))
    _flip_member(entry, "vertices.npy")
    again = e.load()  # rebuilt, not a zlib traceback
    np.testing.assert_array_equal(again.vertices, first.vertices)


def test_names_of_files_and_long_names(tmp_path):
    import trimesh

    from bimanwarp.library import atomic_write_bytes, list_objects, safe_name

    folder = tmp_path / "m"
    folder.mkdir()
    b = trimesh.creation.box((0.2, 0.1, 0.1))
    for n in ("杯子.obj", "碗.obj", "盆.stl", "a b.obj", "a#b.obj"):
        b.export(folder / n)
    names = [e.name for e in list_objects(folder)]
    assert len(set(names)) == 5 and all(safe_name(n) == n for n in names), names
    long = tmp_path / ("x" * 250 + ".npz")  # a legal file name whose temp name would not be
    atomic_write_bytes(long, b"data")
    assert long.read_bytes() == b"data" and not list(tmp_path.glob(".*tmp*"))


def test_pack_formats(tmp_path, reference):
    D.pack(reference, tmp_path / "a.tar.xz")
    with tarfile.open(tmp_path / "a.tar.xz", "r:xz") as tf:  # xz indeed, not a plain tar so named
        assert any(n.endswith("manifest.json") for n in tf.getnames())
    with pytest.raises(BimanwarpError, match="pack writes"):
        D.pack(reference, tmp_path / "a.zip")
    with pytest.raises(BimanwarpError, match="N >= 1"):
        D.run_dataset("library:0", 1, tmp_path / "none", steps=1, device="cpu")


def test_config_hash_survives_fields_added_at_their_neutral_value():
    """Shards made at b8f3917, before LiftProtocol's collision fields (contacts, collide_every, ...), keep their
    config hash and resume (config.HASH_NEUTRAL); a non-neutral value of such a field enters the hash, and the
    experiments' protocol key reads a record without the field as the neutral value."""
    from dataclasses import asdict, replace

    from bimanwarp.config import DEFAULT, DEFAULT_VALIDATION, STRICT_VALIDATION
    from bimanwarp.dataset import config_hash, lift_validator, run_config
    from bimanwarp.experiments import _protocol_key

    def h(v, n=8, bs=None):
        return config_hash(run_config(n, None, 0, bs, DEFAULT, v))

    def drive(v):  # every dataset before 2026-12-23: drive damping (LiftProtocol.damping's neutral value), 8 substeps,
        # and (before 2026-12-24) MuJoCo-Warp's detection every substep at zero gap
        return replace(v, lift=replace(v.lift, damping="drive", substeps=8, collide_every=1, contact_gap=0.0))

    assert h(lift_validator(drive(DEFAULT_VALIDATION))) == "af01363ece26afef7e77666addcebb253263009167453c1ea6673454943e0ffe"  # as at b8f3917
    assert h(lift_validator(drive(STRICT_VALIDATION)), 500, 128) == "421888be197dd01324f37bca8564cf2e6f4dc7eec2f6970f7f3cb60e697771fe"
    # the default before 2026-12-24 (detection every substep; `--collide-every 1`, which also zeroes the unused gap): its
    # datasets keep their hash, as computed at e4eed48
    every = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, collide_every=1, contact_gap=0.0))
    assert h(lift_validator(every)) == "80e88e8fa4c48d6bf71127c696e06d8ad231fb2c7bbe5aa682a76f9f5aa295e6" != h(lift_validator())
    # ... from the Python API too, where the gap keeps its default (unread by detection every substep)
    api = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, collide_every=1))
    assert h(lift_validator(api)) == h(lift_validator(every))
    # the screen: off (0) hashes as before whatever its unread margin / capacity; on, it is another run
    off = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, screen_margin=0.3, screen_capacity=0.5))
    on = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, screen_substeps=8))
    assert h(lift_validator(off)) == h(lift_validator()) != h(lift_validator(on))
    # its early start (the results of the screen alone, only some re-runs started sooner) is no other run either
    early = replace(on, lift=replace(on.lift, screen_early_step=80, screen_early_move=0.01))
    assert h(lift_validator(early)) == h(lift_validator(on))
    # how the substeps are stepped (Newton's State synchronized every substep or once per control step) is no other run
    sub = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, state_sync="substep"))
    det = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, deterministic=True))
    tile = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, hessian="mujoco_warp"))  # nor how the Hessian is factored
    assert h(lift_validator(sub)) == h(lift_validator(det)) == h(lift_validator(tile)) == h(lift_validator())
    # the default's joint damping and 16 substeps are other validators: their shards are not those of an older run
    assert h(lift_validator()) != h(lift_validator(drive(DEFAULT_VALIDATION)))
    eight = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, substeps=8))
    assert len({h(lift_validator()), h(lift_validator(eight)), h(lift_validator(drive(DEFAULT_VALIDATION)))}) == 3
    assert h(None) == "dbec51505bc88339aed25506db0c5f28b6505697df130a061c0845f0a3bf595a"
    for over in (dict(contacts="newton"), dict(hull_vertices=0), dict(multiccd=True), dict(contact_timeconst=0.005),
                 dict(noslip_iterations=10)):
        assert h(lift_validator(replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, **over)))) != h(lift_validator())
    cur = asdict(DEFAULT_VALIDATION.lift)
    new = {**cur, "collide_every": 1, "contact_gap": 0.0}  # today's protocol with the collision fields at their neutral values
    old = {k: v for k, v in new.items() if k not in ("contacts", "collide_every", "contact_gap", "broad_phase", "hull_vertices", "multiccd",
                                                     "contact_timeconst", "noslip_iterations")}
    assert _protocol_key(old) == _protocol_key(new) != _protocol_key({**new, "contacts": "newton"})
    no_damping = {k: v for k, v in new.items() if k != "damping"}  # a record from before the field: drive damping
    assert _protocol_key(no_damping) == _protocol_key({**new, "damping": "drive"}) != _protocol_key(new)
    assert _protocol_key({**new, "substeps": 8}) != _protocol_key(new)  # the time step decides verdicts too
    # one collision pass per control step: collide_every 0 and K = substeps are the same protocol, every substep another
    assert _protocol_key({**cur, "collide_every": cur["substeps"]}) == _protocol_key(cur) != _protocol_key({**cur, "collide_every": 1})
    assert _protocol_key(old) != _protocol_key(cur)  # a record from before the fields is not today's default


def test_object_density_validator_lifts_each_object_at_its_own_density(monkeypatch):
    """lift_validator(object_density=True) (`bimanwarp dataset` without --density) lifts an object of
    its own density at that density, one of the protocol's density with the protocol unchanged, and
    leaves the config hash alone; the CLI passes it exactly when --density is absent."""
    import types

    import bimanwarp.dataset as D
    import bimanwarp.validate as V
    from bimanwarp.cli import main
    from bimanwarp.config import DEFAULT, DEFAULT_VALIDATION

    seen = []
    monkeypatch.setattr(V, "validate", lambda obj, grasps, cfg=None, device=None: seen.append(cfg) or "result")
    fn = D.lift_validator(object_density=True)
    assert fn(types.SimpleNamespace(density=800.0), None) == "result" and seen[-1].lift.density == 800.0
    fn(types.SimpleNamespace(density=2500.0), None)
    assert seen[-1] is DEFAULT_VALIDATION  # equal density: the protocol itself
    D.lift_validator()(types.SimpleNamespace(density=800.0), None)
    assert seen[-1].lift.density == 2500.0  # without the option: the protocol's

    def h(v):
        return D.config_hash(D.run_config(8, None, 0, None, DEFAULT, v))

    assert h(D.lift_validator(object_density=True)) == h(D.lift_validator())
    calls = []

    def fake(cfg=None, device=None, object_density=False):
        calls.append(object_density)
        raise SystemExit(0)  # stop before any work

    monkeypatch.setattr(D, "lift_validator", fake)
    for extra, want in (([], True), (["--density", "500"], False)):
        with pytest.raises(SystemExit):  # raised by the stand-in, so main reached it
            main(["dataset", "--objects", "library:1", "--out", "unused", "--validate", "--device", "cpu", *extra])
        assert calls[-1] is want
