"""A local Ray run (2 CPU workers) writes the same shards and manifest as a serial run, and resumes like one."""

import hashlib
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from bimanwarp import dataset as D  # noqa: E402
from bimanwarp.library import CACHE_ENV  # noqa: E402

SOURCE, N, STEPS, SEED = "library:basin_000,tub_000,crate_000", 2, 3, 0
NAMES = ["basin_000", "tub_000", "crate_000"]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path_factory.getbasetemp() / "objcache"))


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster with 2 CPUs, shut down after the module (run_dataset uses it as it is)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _digests(out):
    return {p.stem: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((Path(out) / "shards").glob("*.npz"))}


def test_ray_run_matches_serial_and_resumes(tmp_path, ray_cluster):
    serial, par = tmp_path / "serial", tmp_path / "ray"
    s0 = D.run_dataset(SOURCE, N, serial, steps=STEPS, seed=SEED, device="cpu")
    events = []
    s1 = D.run_dataset(SOURCE, N, par, steps=STEPS, seed=SEED, device="cpu", ray_address="local", ray_workers=2,
                       progress=events.append)
    assert s0.done == s1.done == NAMES and s1.grasps == s0.grasps == len(NAMES) * N and not s1.skipped
    assert _digests(par) == _digests(serial) and sorted(_digests(par)) == sorted(NAMES)  # byte-identical, nothing else
    ms, mr = D.read_manifest(serial), D.read_manifest(par)
    assert mr["configs"] == ms["configs"] and not mr["failed"]
    for n in NAMES:
        for k in ("shard_sha256", "grasps", "requested", "clean", "dropped_nonfinite", "content_hash", "config_hash", "seed",
                  "device", "diameter"):
            assert mr["objects"][n][k] == ms["objects"][n][k], (n, k)
        assert "worker" in mr["objects"][n] and "worker" not in ms["objects"][n]
    assert {r["worker"] for r in mr["objects"].values()} <= {mr["objects"][NAMES[0]]["worker"]}  # one host, no GPU
    assert [e.event for e in events][0] == "start" and sorted(e.name for e in events[1:]) == sorted(NAMES)
    assert events[-1].objects_done == 3 and events[-1].grasps_done == 6 and events[-1].grasps_per_s > 0
    assert all(p is None for p in D.verify_dataset(par).values())
    assert ray.is_initialized()  # an initialized Ray is used, not shut down

    # an interrupted Ray run: one shard lost, one entry lost -> a Ray rerun redoes exactly those
    (par / "shards" / "tub_000.npz").unlink()
    m = D.read_manifest(par)
    del m["objects"]["crate_000"]
    D.write_manifest(par, m)
    s2 = D.run_dataset(SOURCE, N, par, steps=STEPS, seed=SEED, device="cpu", ray_address="local", ray_workers=2)
    assert s2.skipped == ["basin_000"] and s2.done == ["tub_000", "crate_000"]
    assert s2.redone == {"tub_000": "shard missing", "crate_000": "no manifest entry"}
    assert _digests(par) == _digests(serial)
    # and a serial rerun of the Ray folder has nothing to do
    s3 = D.run_dataset(SOURCE, N, par, steps=STEPS, seed=SEED, device="cpu")
    assert s3.skipped == NAMES and not s3.done


def test_ray_interrupted_by_the_driver_keeps_a_valid_manifest(tmp_path, ray_cluster):
    out = tmp_path / "ds"

    def stop_after_one(p):
        if p.event == "done":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu", ray_address="local", ray_workers=2,
                      progress=stop_after_one)
    first = set(D.read_manifest(out)["objects"])
    assert len(first) == 1 and all(p is None for p in D.verify_dataset(out).values())
    s = D.run_dataset(SOURCE, N, out, steps=STEPS, seed=SEED, device="cpu", ray_address="local", ray_workers=2)
    assert set(s.skipped) == first and set(s.done) == set(NAMES) - first
    assert sorted(D.read_manifest(out)["objects"]) == sorted(NAMES)


def test_ray_arguments_are_checked(tmp_path, ray_cluster):
    with pytest.raises(D.BimanwarpError, match="no GPUs"):
        D.run_dataset("library:basin_000", N, tmp_path, steps=STEPS, device="cuda", ray_address="local")
    with pytest.raises(D.BimanwarpError, match="at least 1"):
        D.run_dataset("library:basin_000", N, tmp_path, steps=STEPS, ray_address="local", ray_workers=0)
