"""The `bimanwarp` command: help, info, inspect, dataset (run, resume, export, pack), experiment."""

import subprocess
import sys
import tarfile

from bimanwarp.cli import main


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
    assert main(["dataset", "pack", str(out), str(tmp_path / "ds.tar")]) == 0
    with tarfile.open(tmp_path / "ds.tar") as t:
        assert any(n.endswith("manifest.json") for n in t.getnames())
    assert main(["experiment", "diversity", "--data", str(out)]) == 0
    assert "H_mean" in capsys.readouterr().out
    assert main(["dataset", "pack", str(out)]) == 2
    assert main(["experiment", "diversity", "--data", str(out), "--successful"]) == 2  # not validated
