"""``bimanwarp view``: inputs, the viser server's scene state, path traversal, and headless Chromium.

The browser test saves its screenshots to ``$ARTIFACTS/view`` (default ``tests/artifacts/view``,
git-ignored). It needs Debian's ``chromium`` and ``chromium-driver`` (``.ci/run`` installs them);
under ``CI=true`` it fails instead of skipping when they are missing.
"""

from __future__ import annotations

import http.client
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from bimanwarp.errors import BimanwarpError

from .grasp_files import write_files

ARTIFACTS = Path(os.environ.get("ARTIFACTS", Path(__file__).parent / "artifacts")) / "view"
IN_CI = os.environ.get("CI", "").lower() == "true"


@pytest.fixture(scope="module")
def files(tmp_path_factory, hand_pair):
    return write_files(tmp_path_factory.mktemp("view"), hand_pair)


@pytest.fixture(scope="module")
def viewer(files):
    from bimanwarp.view import serve

    v = serve(files["validated"], port=0, recording=files["recording"])
    yield v
    v.close()


def _palm(v, side="right"):
    n = v.node(f"/hands/{side}/palm")
    return np.r_[n.position, n.wxyz]


# ----------------------------------------------------------------------------- inputs
def test_inputs_and_validation_results(files, tmp_path):
    from bimanwarp.view import Sources, load_grasp_file

    src = load_grasp_file(files["validated"])
    assert len(src.grasps) == 3 and list(src.results()) == ["success", "penetration", "slipped"]
    assert list(src.select("slipped")) == [2] and list(src.select("all")) == [0, 1, 2] and src.select("no contact").size == 0
    assert list(load_grasp_file(files["npz"]).results()) == ["success", "penetration", "slipped"]
    plain = load_grasp_file(files["plain"])
    assert plain.results() is None
    with pytest.raises(BimanwarpError, match="not validated"):
        plain.select("success")
    rec = Sources(files["recording"])
    assert rec.recording is not None and rec.recording.grasp_index == 0 and rec.recording.body_tf.shape[:3] == (5, 6, 2)
    assert not rec.get().has_contacts
    # --recording beside grasps: only a recording of one of these grasps (its object, the pose of the grasp it names)
    both = Sources(files["validated"])
    both.attach_recording(files["recording"])
    assert both.recording.grasp_index == 0
    with pytest.raises(BimanwarpError, match="is a recording already"):
        Sources(files["recording"]).attach_recording(files["recording"])
    from bimanwarp.grasps import GraspSet

    g = GraspSet.load_npz(files["npz"])
    swapped = g.select([1, 0, 2]).save_npz(tmp_path / "swapped.npz")
    with pytest.raises(BimanwarpError, match="a recording of grasp 0 of 'box', which is not grasp 0 of"):
        Sources(swapped).attach_recording(files["recording"])
    other = GraspSet(**{**{k: getattr(g, k) for k in ("pose", "contacts", "energy", "terms", "object_vertices", "object_faces",
                                                       "object_density", "object_friction", "object_scale", "meta")},
                        "object_name": "crate"}).save_npz(tmp_path / "crate.npz")
    with pytest.raises(BimanwarpError, match="a recording of 'box', not of an object of"):
        Sources(other).attach_recording(files["recording"])


def test_recording_alone_starts_in_playback(files):
    from bimanwarp.view import serve

    v = serve(files["recording"], port=0)
    try:
        assert v.playing_recording and v.node("/load").visible and v.gui_filter.disabled
        v.show_frame(5, 4)  # trial +z, last step: the synthetic object slid 4 cm up
        np.testing.assert_allclose(np.array(v.node("/object").position), [0.0, 0.0, 0.04], atol=1e-6)
    finally:
        v.close()
    with pytest.raises(BimanwarpError, match="not validated"):
        serve(files["plain"], port=0, result="success")  # fails before a server starts


def test_bad_inputs_give_one_line_errors(tmp_path, files, capsys):
    from bimanwarp.cli import main
    from bimanwarp.view import Sources

    junk = tmp_path / "junk.usda"
    junk.write_text("this is not USD\n")
    bad_npz = tmp_path / "bad.npz"
    bad_npz.write_bytes(b"PK\x03\x04 truncated")
    (tmp_path / "empty_dir").mkdir()
    other = tmp_path / "notes.txt"
    other.write_text("hi")
    cases = {tmp_path / "missing.usda": "no such file", junk: "cannot open as a USD stage", bad_npz: "not a readable .npz",
             tmp_path / "empty_dir": "not a bimanwarp dataset", other: "expected a grasp stage"}
    for path, msg in cases.items():
        with pytest.raises(BimanwarpError, match=msg):
            Sources(path)
        assert main(["view", str(path), "--port", "0"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("bimanwarp: error: ") and msg in err[0], err
    assert main(["view", str(files["validated"]), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_dataset_folder(tmp_path, files):
    from bimanwarp.dataset import config_hash, shard_arrays, write_manifest
    from bimanwarp.view import Sources, load_grasp_file

    g = load_grasp_file(files["validated"]).grasps
    (tmp_path / "shards").mkdir()
    data = shard_arrays(g, np.ones(3, bool), {"reason": np.array(["ok", "slipped", "ok"])}, 0.24, "c", config_hash({}), "test")
    np.savez(tmp_path / "shards" / "box.npz", **data)
    write_manifest(tmp_path, {"format": "bimanwarp.dataset/1", "objects": {"box": {"shard": "shards/box.npz"}}})
    src = Sources(tmp_path)
    assert src.names == ["box"] and list(src.get("box").select("success")) == [0, 2]
    with pytest.raises(BimanwarpError, match="no object"):
        src.get("kettle")


# ----------------------------------------------------------------------------- the server's scene state
def test_scene_nodes_step_filter_and_recording(viewer, hand_pair):
    v = viewer
    names = set(v.node_names())
    bodies = hand_pair.spec.body_names
    assert "/object" in names and {"/contacts/points", "/contacts/normals"} <= names
    assert all(f"/hands/{s}/{b}" in names for s in ("right", "left") for b in bodies)
    assert any(n.startswith("/hands/left/palm/") for n in names)  # the palm's visual mesh
    v.set_filter("all")
    v.show(0)
    a = {s: _palm(v, s) for s in ("right", "left")}
    pts0 = np.array(v.node("/contacts/points").points)
    v.step(+1)
    assert v.index == 1
    for s in ("right", "left"):
        assert not np.allclose(_palm(v, s), a[s])
    assert not np.allclose(np.array(v.node("/contacts/points").points), pts0)
    assert "grasp **1**" in v.gui_info.content and "penetration" in v.gui_info.content
    v.step(-1)
    np.testing.assert_allclose(_palm(v), a["right"], atol=1e-6)
    v.set_filter("slipped")
    assert list(v.shown) == [2] and v.index == 2
    v.step(+1)
    assert v.index == 2  # one grasp passes the filter: stepping wraps onto itself
    v.set_filter("no contact")
    assert len(v.shown) == 0 and not v.node("/hands/right/palm").visible
    v.set_filter("all")
    # recording playback: the object follows the recorded trajectory (trial +x: 1 cm per step along +x)
    v.show_frame(1, 0)
    x0 = np.array(v.node("/object").position)
    v.show_frame(1, 3)
    np.testing.assert_allclose(np.array(v.node("/object").position) - x0, [0.03, 0.0, 0.0], atol=1e-6)
    assert v.node("/load").visible and not v.node("/contacts/points").visible
    v.set_recording_mode(False)
    np.testing.assert_allclose(np.array(v.node("/object").position), 0.0)


# ----------------------------------------------------------------------------- path traversal
def _get(port: int, target: str) -> tuple[int, bytes]:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        c.putrequest("GET", target, skip_host=False, skip_accept_encoding=True)  # the target goes out byte for byte
        c.endheaders()
        r = c.getresponse()
        return r.status, r.read()
    except (http.client.HTTPException, ConnectionError):
        return 0, b""
    finally:
        c.close()


def test_server_serves_nothing_outside_its_client(viewer, files, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET-7f3a\n")
    status, body = _get(viewer.port, "/")
    assert status == 200 and b"<html" in body.lower()  # the bundled viser client
    grasp_bytes = Path(files["validated"]).read_bytes()[:200]
    up = "/.." * 12
    targets = [
        f"{up}/etc/passwd", "/../../etc/passwd", "/%2e%2e/%2e%2e/%2e%2e/etc/passwd", "/..%2f..%2f..%2f..%2fetc%2fpasswd",
        "/%2e%2e%5c%2e%2e%5c%2e%2e%5cetc%5cpasswd", "/..\\..\\..\\etc\\passwd", "//etc/passwd", "/index.html/../../../../etc/passwd",
        "/%252e%252e/%252e%252e/etc/passwd", f"{up}{secret}", f"/{'%2e%2e/' * 12}{str(secret).lstrip('/')}", str(secret),
        f"{up}{files['validated']}", f"/{Path(files['validated']).name}", f"/{Path(files['npz']).name}", f"{up}{Path(__file__).resolve()}",
    ]
    for t in targets:
        status, body = _get(viewer.port, t)
        assert b"TOP-SECRET" not in body and b"root:x:" not in body and grasp_bytes not in body and b"ARTIFACTS" not in body, t
        assert status != 200, (t, status)


# ----------------------------------------------------------------------------- headless Chromium
def _chrome():
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        if IN_CI:
            pytest.fail("selenium is not installed (pip install -e '.[test]')")
        pytest.skip("selenium is not installed")
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not browser or not driver:
        if IN_CI:
            pytest.fail("chromium / chromium-driver missing (apt-get install chromium chromium-driver; .ci/run does)")
        pytest.skip("chromium / chromium-driver not installed")
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1200,800", "--enable-unsafe-swiftshader",
              "--use-angle=swiftshader", "--ignore-gpu-blocklist", "--disable-extensions"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(driver), options=opts)


def _wait(cond, timeout: float, what: str):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _pixels(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return (mpimg.imread(path)[..., :3] * 255).astype(np.int16)


def test_browser_shows_and_steps_grasps(files, hand_pair):
    from selenium.webdriver.common.by import By

    from bimanwarp.view import serve

    drv = _chrome()
    v = serve(files["validated"], port=0)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        drv.set_page_load_timeout(60)
        drv.get(v.url)
        _wait(lambda: len(v.server.get_clients()) > 0, 60, "the browser to connect to the viser server")
        _wait(lambda: len(drv.find_elements(By.TAG_NAME, "canvas")) > 0, 30, "the three.js canvas")
        _wait(lambda: any(b.text.strip() == "Next" for b in drv.find_elements(By.TAG_NAME, "button")), 30, "the GUI panel")
        names = set(v.node_names())
        assert "/object" in names and "/hands/right/palm" in names and "/hands/left/palm" in names
        _wait(lambda: v.displayed == 0, 20, "the first grasp to be drawn")
        before = {s: _palm(v, s) for s in ("right", "left")}
        time.sleep(2.0)  # let the client draw the scene it was sent
        shot0 = ARTIFACTS / "grasp0.png"
        drv.save_screenshot(str(shot0))
        next(b for b in drv.find_elements(By.TAG_NAME, "button") if b.text.strip() == "Next").click()  # through the browser
        _wait(lambda: v.displayed == 1, 20, "the Next button to reach the server and the scene to update")
        for s in ("right", "left"):
            assert not np.allclose(_palm(v, s), before[s])
        time.sleep(2.0)
        shot1 = ARTIFACTS / "grasp1.png"
        drv.save_screenshot(str(shot1))
        from selenium.webdriver.common.keys import Keys

        drv.find_element(By.TAG_NAME, "body").send_keys(Keys.ARROW_RIGHT)  # the arrow keys step too (viser hotkeys)
        _wait(lambda: v.displayed == 2, 20, "the right-arrow key to reach the server and the scene to update")
        a, b = _pixels(shot0), _pixels(shot1)
        assert a.shape == b.shape and a.std() > 1.0  # not a blank page
        changed = np.mean(np.any(np.abs(a - b) > 8, axis=-1))
        assert changed > 0.002, f"only {changed:.4%} of the pixels changed between grasp 0 and grasp 1"
    finally:
        drv.quit()
        v.close()
