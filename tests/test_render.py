"""``bimanwarp render``: a PNG grid of grasps from MuJoCo's offscreen renderer (OSMesa when headless).

Renders run in a subprocess of the CLI: MuJoCo picks its OpenGL backend when it is first
imported, and other tests of this session import it without one.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .grasp_files import write_files


@pytest.fixture(scope="module")
def files(tmp_path_factory, hand_pair):
    return write_files(tmp_path_factory.mktemp("render"), hand_pair)


def _cli(*args, timeout=300, cwd=None):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    return subprocess.run([sys.executable, "-m", "bimanwarp.cli", *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout,
                          cwd=cwd)


def _pixels(path):
    import matplotlib.image as mpimg

    return (mpimg.imread(path)[..., :3] * 255).astype(np.int16)


def test_render_png_differs_between_grasps(files, tmp_path):
    outs = []
    for i in (0, 1):
        out = tmp_path / f"g{i}.png"
        r = _cli("render", files["validated"], "--grasps", i, "--tile", "200x160", "--out", out)
        assert r.returncode == 0, r.stderr[-2000:]
        assert out.is_file() and out.stat().st_size > 1000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        outs.append(_pixels(out))
    a, b = outs
    assert a.shape == b.shape and a.std() > 5  # not blank
    changed = np.mean(np.any(np.abs(a - b) > 8, axis=-1))
    assert changed > 0.01, f"only {changed:.2%} of the pixels differ between grasps 0 and 1"
    # without --out: <input name>_render.png in the current folder
    grid = tmp_path / f"{Path(files['validated']).stem}_render.png"
    r = _cli("render", Path(files["validated"]).resolve(), "--filter", "all", "--n", 3, "--tile", "120x100", "--no-contacts", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert grid.is_file(), sorted(p.name for p in tmp_path.iterdir())
    h, w = _pixels(grid).shape[:2]
    assert w == 2 * 120 and h >= 2 * 100  # 3 tiles on a 2 x 2 grid (+ the title row)


def test_render_errors(files, tmp_path, capsys):
    from bimanwarp.cli import main

    cases = [
        ([tmp_path / "missing.usda"], "no such file"),
        ([files["validated"], "--out", tmp_path / "x.jpg"], "must end in .png"),
        ([files["validated"], "--grasps", "7"], "out of range"),
        ([files["validated"], "--grasps", "a,b"], "comma-separated"),
        ([files["validated"], "--filter", "no contact"], "no grasp with validation result"),
        ([files["plain"], "--filter", "success"], "not validated"),
        ([files["validated"], "--n", "0"], "at least 1"),
        ([files["validated"], "--tile", "big"], "WIDTHxHEIGHT"),
        ([files["validated"], "--cols", "0"], "--cols must be at least 1"),
    ]
    for args, msg in cases:
        if "--out" not in map(str, args):
            args = [*args, "--out", tmp_path / "never.png"]
        assert main(["render", *map(str, args)]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("bimanwarp: error: ") and msg in err[0], (args, err)
    assert not (tmp_path / "never.png").exists()


def test_single_hand_grasp_is_framed_without_its_parked_hand(hand_pair):
    """A single-hand baseline's other hand waits 50 m away: the render frames the object and the
    used hand only (else every tile shows empty sky), and only that hand's contacts are drawn."""
    from .grasp_files import box_grasps

    from bimanwarp.init import park_hand
    from bimanwarp.render import build_scene, pose_scene
    from bimanwarp.view import GraspSource, pose_grasps

    g = box_grasps(hand_pair)
    g.pose = park_hand(g.pose, hand_pair, 1)
    g.meta["hand_mode"] = "right"
    posed = pose_grasps(hand_pair, GraspSource(name="box", grasps=g), [0])[0]
    assert posed.active == (0,) and len(posed.contacts) == 4 and np.all(posed.contact_side == 0)
    assert np.linalg.norm(posed.body_tf[1, 0, :3]) > 10  # the parked hand really is far away
    scene = build_scene(g.object_vertices, g.object_faces, hand_pair, n_contacts=4)
    centre, radius = pose_scene(scene, posed)
    assert radius < 0.5 and np.linalg.norm(centre) < 0.3
    g.meta["hand_mode"] = "both"  # the same poses as a bimanual grasp: the far hand is framed too
    centre, radius = pose_scene(scene, pose_grasps(hand_pair, GraspSource(name="box", grasps=g), [0])[0])
    assert radius > 10


def test_a_recordings_tile_names_the_recorded_grasp(files):
    """A recording's one grasp is labelled with the index it had in its grasp file and how far the object moved."""
    from bimanwarp.render import _label
    from bimanwarp.view import Sources

    src = Sources(files["recording"]).get()
    rec = Sources(files["recording"]).recording
    moved = float(rec.displacement.max()) * 1e3
    assert _label(src, 0) == f"grasp {rec.grasp_index} (recording)  ·  moved {moved:.1f} mm"
    assert moved > 1.0  # the synthetic recording's object slides 1 cm per step
