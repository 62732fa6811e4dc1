"""The built-in object library, object sources and the preprocessing cache (Warp CPU)."""

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from bimanwarp import library as L
from bimanwarp.config import LIBRARY
from bimanwarp.errors import BimanwarpError


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv(L.CACHE_ENV, str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def library_objects(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(L.CACHE_ENV, str(tmp_path_factory.mktemp("libcache")))
        yield L.load_objects("library")


def test_names_distinct_stable_and_seeded():
    names = L.object_names(100)
    assert len(names) == len(set(names)) == 100
    assert names[:3] == ["basin_000", "tub_000", "crate_000"]
    assert L.object_names(40) == names[:40]  # a prefix: asking for more never renames
    counts = L.family_counts(names)
    assert set(counts) == set(L.FAMILIES) and min(counts.values()) >= 6 and sum(counts.values()) == 100
    other = L.object_names(100, seed=1)
    assert not set(other) & set(names) and other[0] == "basin_1000"
    assert L.parse_name("basin_017") == ("basin", 17)
    for bad in ("basin", "spoon_001", "basin_1", "../basin_001"):
        with pytest.raises(BimanwarpError):
            L.parse_name(bad)


def test_generator_is_deterministic_in_and_across_processes():
    names = ["basin_017", "kettle_003", "pan_001"]  # pan_001 needs a redraw (see library_mesh)
    meshes = [L.library_mesh(n) for n in names]
    for n, (v, f) in zip(names, meshes):
        v2, f2 = L.library_mesh(n)
        assert np.array_equal(v, v2) and np.array_equal(f, f2)
    code = "import hashlib, numpy as np; from bimanwarp.library import library_mesh\n" \
           f"for n in {names!r}:\n    v, f = library_mesh(n); print(hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120).stdout.split()
    out = [w for w in out if len(w) == 64 and all(c in "0123456789abcdef" for c in w)]  # Warp may print its banner
    import hashlib

    assert out == [hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest() for v, f in meshes]
    # different names give different shapes
    assert len({hashlib.sha256(L.library_mesh(n)[0].tobytes()).hexdigest() for n in L.object_names(30)}) == 30


def test_every_library_object_is_watertight_at_the_requested_diameter(library_objects):
    objs = library_objects
    assert len(objs) == LIBRARY.n_objects == 100
    assert [o.name for o in objs] == L.object_names(100)
    hashes = set()
    for o in objs:
        m = o.trimesh
        assert m.is_watertight and m.is_winding_consistent, o.name
        assert m.volume > 0 and m.body_count == 1, o.name
        assert o.diameter == pytest.approx(LIBRARY.diameter, rel=1e-6), o.name
        assert o.repairs == [], (o.name, o.repairs)  # clean by construction: make_object repairs nothing
        assert np.allclose(m.center_mass, 0, atol=1e-9), o.name
        assert o.source == f"library:{o.name}"
        hashes.add(L.object_hash(o))
    assert len(hashes) == 100  # 100 distinct objects


def test_other_diameters_and_properties():
    for name, d in (("bucket_004", 0.2), ("ring_002", 0.7), ("appliance_001", 0.1)):
        o = L.make_library_object(name, diameter=d, density=500.0, friction=0.5)
        assert o.diameter == pytest.approx(d, rel=1e-6) and o.trimesh.is_watertight and not o.repairs
        assert (o.density, o.friction) == (500.0, 0.5)


def test_cache_hits_are_identical_and_bad_entries_are_rebuilt(tmp_path):
    cdir = L.cache_dir("objects")
    assert cdir == tmp_path / "cache" / "objects"
    a = L.make_library_object("tub_003")
    files = sorted(cdir.glob("*.npz"))
    assert len(files) == 1 and not list(cdir.glob(".*"))  # no temp file left behind
    b = L.make_library_object("tub_003")
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert (a.scale, a.repairs, a.source) == (b.scale, b.repairs, b.source) and np.array_equal(a.offset, b.offset)
    c = L.make_library_object("tub_003", cache=False)
    assert np.array_equal(a.vertices, c.vertices) and a.scale == c.scale
    # another diameter is another entry
    L.make_library_object("tub_003", diameter=0.5)
    assert len(list(cdir.glob("*.npz"))) == 2
    files[0].write_bytes(b"garbage")  # a damaged entry is rebuilt, not trusted
    d = L.make_library_object("tub_003")
    assert np.array_equal(a.vertices, d.vertices)
    assert L.load_objects("library:tub_003", cache=True)[0].scale == a.scale


def test_folder_mesh_and_usd_sources(tmp_path):
    from bimanwarp.usd import write_object_stage

    folder = tmp_path / "meshes"
    folder.mkdir()
    meshes = {n: L.library_mesh(n) for n in ("basin_001", "bottle_002", "ring_000")}
    trimesh.Trimesh(*meshes["basin_001"]).export(folder / "my basin.obj")
    trimesh.Trimesh(*meshes["bottle_002"]).export(folder / "bottle.stl")
    trimesh.Trimesh(*meshes["ring_000"]).export(folder / "bottle.ply")  # same stem: names keep the suffix
    (folder / "notes.txt").write_text("not a mesh")
    entries = L.list_objects(folder)
    assert [e.name for e in entries] == ["bottle_ply", "bottle_stl", "my_basin"]
    objs = L.load_objects(folder, diameter=0.25)
    assert all(o.trimesh.is_watertight and o.diameter == pytest.approx(0.25, rel=1e-6) for o in objs)
    assert L.load_objects(folder / "bottle.stl")[0].name == "bottle"
    again = L.load_objects(folder, diameter=0.25)  # from the cache
    assert all(np.array_equal(a.vertices, b.vertices) for a, b in zip(objs, again))

    stage = write_object_stage(tmp_path / "many.usda", [(n, v, f, {"density": 700.0}) for n, (v, f) in meshes.items()])
    objs = L.load_objects(stage, diameter=0.3)
    assert [o.name for o in objs] == list(meshes)
    assert all(o.density == 700.0 and o.diameter == pytest.approx(0.3, rel=1e-6) for o in objs)

    for bad in (tmp_path / "nowhere", folder / "notes.txt", "library:9x", "library:spoon_001", "libraryX"):
        with pytest.raises(BimanwarpError):
            L.list_objects(bad)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BimanwarpError, match="no mesh files"):
        L.list_objects(empty)


def test_library_source_strings():
    assert [e.name for e in L.list_objects("library:4")] == L.object_names(4)
    assert [e.name for e in L.list_objects("library:2:3")] == ["basin_3000", "tub_3000"]
    assert [e.name for e in L.list_objects("library:pot_004,ring_001")] == ["pot_004", "ring_001"]
    assert len(L.list_objects("library")) == LIBRARY.n_objects
    assert all(e.diameter == LIBRARY.diameter for e in L.list_objects("library:3"))
    assert L.list_objects("library:1", diameter=0.2)[0].diameter == 0.2
    with pytest.raises(BimanwarpError, match="repeated"):
        L.list_objects("library:pot_004,pot_004")
