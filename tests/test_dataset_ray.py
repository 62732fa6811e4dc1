"""A local Ray run (2 CPU workers) writes the same shards and manifest as a serial run, and resumes like one."""

import hashlib
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

# one pytest-xdist worker runs this module in order (README test command: --dist loadgroup): its first test needs no
# cluster running yet, and two local Ray clusters side by side would share the two CPUs of the CI machine
pytestmark = pytest.mark.xdist_group("ray")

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


def test_cli_ray_without_address_starts_and_stops_its_own_cluster(tmp_path, capsys):
    """`bimanwarp dataset --ray` (no ADDRESS) starts a local cluster, runs on it, shuts it down; the
    shards are those of the library API's Ray run below (same objects, seeds). First in the module:
    no cluster is running yet (the module fixture starts its own later)."""
    from bimanwarp.cli import main

    assert not ray.is_initialized()
    out = tmp_path / "cli"
    assert main(["dataset", "--objects", "library:basin_000,tub_000", "--grasps-per-object", "1", "--steps", "2", "--out", str(out),
                 "--device", "cpu", "--ray", "--ray-workers", "2"]) == 0
    assert "2 synthesized" in " ".join(capsys.readouterr().out.split())
    assert not ray.is_initialized()  # the cluster it started is gone
    assert sorted(D.read_manifest(out)["objects"]) == ["basin_000", "tub_000"] and not any(D.verify_dataset(out).values())
    serial = D.run_dataset("library:basin_000,tub_000", 1, tmp_path / "serial", steps=2, device="cpu")
    assert serial.done == ["basin_000", "tub_000"] and _digests(out) == _digests(tmp_path / "serial")


def test_bench_scaling_tool_on_cpu(tmp_path):
    """tools/bench_scaling.py (the multi-GPU harness of issue 8) on 1 and 2 CPU workers: one JSON line,
    an untimed warm-up, both runs complete with this run's own grasps, identical shards; existing run
    folders are refused before any work."""
    import json
    import subprocess
    import sys

    tool = Path(__file__).resolve().parents[1] / "tools" / "bench_scaling.py"
    args = [sys.executable, str(tool), "--objects", "library:basin_000,tub_000", "--grasps", "1", "--steps", "2", "--workers", "1,2",
            "--device", "cpu", "--out", str(tmp_path / "runs")]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["bench"] == "scaling" and res["warmup_s"] > 0 and res["identical_shards_across_runs"]
    assert [x["workers"] for x in res["runs"]] == [1, 2]
    for x in res["runs"]:
        assert x["complete"] and x["grasps"] == 2 and x["objects"] == 2 and not x["shard_problems"] and x["grasps_per_s"] > 0
    assert res["runs"][0]["scaling_efficiency"] == 1.0
    again = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert again.returncode != 0 and "run folders exist already" in again.stderr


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
