"""BimanGrasp-DDPM: shapes, schedule, overfitting a toy set, checkpoints, post-process, errors."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from bimanwarp.ddpm.denoiser import Denoiser
from bimanwarp.ddpm.diffusion import Schedule
from bimanwarp.ddpm.pointnet import PointNet
from bimanwarp.ddpm.train import (ModelConfig, ObjectGrasps, TrainConfig, augment_rotations, load_checkpoint, rotate_grasps, split_objects,
                                  train)
from bimanwarp.errors import BimanwarpError

TINY = ModelConfig(feature_dim=64, widths=(128, 64), point_widths=(32, 64), T=100, beta_start=1e-3, beta_end=0.2)


@pytest.fixture(scope="module", autouse=True)
def _threads():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def toy_data(n_obj=3, n_grasps=4, seed=0):
    rng = np.random.default_rng(seed)
    return [ObjectGrasps(f"obj{i}", (rng.normal(size=(64, 3)) * (0.05 + 0.05 * i)).astype(np.float32),
                         rng.normal(size=(n_grasps, 62)).astype(np.float32), "toy") for i in range(n_obj)]


def test_shapes():
    pts = torch.randn(2, 500, 3) * 0.1
    f = PointNet()(pts)
    assert f.shape == (2, 1024)
    d = Denoiser()
    assert d(torch.randn(5, 62), torch.tensor([0, 1, 500, 998, 999]), torch.randn(5, 1024)).shape == (5, 62)
    m = ModelConfig().build()
    x = m.sample(pts[0], 3, sampler="ddim", steps=5)
    assert x.shape == (3, 62) and torch.isfinite(x).all()
    assert m.loss(torch.randn(4, 62), pts[:1].expand(4, -1, -1)).ndim == 0
    for bad in (0, -3, m.schedule.T + 1):  # DDIM steps outside 1..T: one clear error, not a silent default
        with pytest.raises(BimanwarpError, match="DDIM needs 1 to T"):
            m.sample(pts[0], 1, sampler="ddim", steps=bad)


def test_loss_with_object_index_matches_one_cloud_per_grasp():
    """Training encodes each object's cloud once and indexes the features: same loss, same gradient."""
    torch.manual_seed(0)
    m = ModelConfig(feature_dim=64, widths=(64, 32), point_widths=(16, 32)).build()
    clouds = torch.randn(3, 200, 3) * 0.1
    obj = torch.tensor([2, 0, 0, 1, 2, 2, 1])
    x0 = torch.randn(len(obj), 62)
    grads = []
    for args in ((clouds[obj],), (clouds, obj)):
        m.zero_grad()
        torch.manual_seed(1)  # same t and eps draws
        loss = m.loss(x0, *args)
        loss.backward()
        grads.append((loss.detach(), [p.grad.clone() for p in m.parameters() if p.grad is not None]))
    (l1, g1), (l2, g2) = grads
    assert torch.allclose(l1, l2, rtol=1e-5, atol=1e-6)
    assert len(g1) == len(g2) and len(g1) > 10
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)


def test_alpha_bar_matches_float64():
    s = Schedule()
    beta = np.linspace(1e-4, 0.02, 1000)
    ref = np.exp(np.cumsum(np.log1p(-beta)))  # independent: sum of logs in float64
    m = ModelConfig().build()
    np.testing.assert_allclose(m.alpha_bar.numpy(), ref, rtol=2e-6)
    np.testing.assert_allclose(s.alpha_bar(), ref, rtol=1e-12)
    assert s.alpha_bar()[-1] < 1e-4  # the chain ends in (almost) pure noise


def test_object_split_is_deterministic():
    names = [f"o{i}" for i in range(20)]
    tr, te = split_objects(names, 0.25, seed=0)
    assert len(te) == 5 and not set(tr) & set(te) and sorted(tr + te) == sorted(names)
    assert split_objects(list(reversed(names)), 0.25, seed=0) == (tr, te)


def test_tiny_model_overfits_and_samples_near_training_grasps(tmp_path):
    data = toy_data()
    cfg = TrainConfig(steps=1000, batch=64, lr=2e-3, n_points=64, test_fraction=0.0, ckpt_every=1000, model=TINY)
    ck = train(None, tmp_path / "ck", cfg, device="cpu", resume=False, data=data)
    L = ck["losses"]
    assert np.mean(L[:20]) > 10 * np.mean(L[-50:]), (np.mean(L[:20]), np.mean(L[-50:]))
    assert (tmp_path / "ck" / "loss.png").exists()
    model, _ = load_checkpoint(tmp_path / "ck")
    torch.manual_seed(0)
    x = model.sample(torch.tensor(data[0].points), 16, sampler="ddpm").numpy()
    train_x = data[0].poses
    others = np.concatenate([d.poses for d in data[1:]])
    d_own = np.linalg.norm(x[:, None] - train_x[None], axis=2).min(1)
    d_other = np.linalg.norm(x[:, None] - others[None], axis=2).min(1)
    spread = np.linalg.norm(train_x[:, None] - train_x[None], axis=2)[np.triu_indices(4, 1)].min()
    assert np.median(d_own) < 0.25 * spread  # samples land on this object's grasps ...
    assert np.median(d_own) < 0.5 * np.median(d_other)  # ... not on the other objects'
    # denoise_from: training grasps noised to step t0 come back nearer to themselves than the noise put them
    g = torch.Generator().manual_seed(1)
    x0 = torch.tensor(train_x)
    for t0 in (5, 20):
        back = model.denoise_from(x0, torch.tensor(data[0].points), t0, generator=g)
        err = (model.normalize(back) - model.normalize(x0)).norm(dim=1)
        ab = float(model.alpha_bar[t0])
        noise = np.sqrt((1 - ab) / ab * x0.shape[1])  # expected distance of x_t0 / sqrt(ab) from x0
        assert float(err.median()) < 0.5 * noise, (t0, float(err.median()), noise)
    with pytest.raises(ValueError, match="t0"):
        model.denoise_from(x0, torch.tensor(data[0].points), TINY.T)


@pytest.mark.parametrize("kind", ["z", "so3"])
def test_rotation_augmentation_turns_the_posed_hands_with_the_object(hand_pair, kind):
    """A grasp turned by rotate_grasps poses both hands exactly where the turned hands of the original are."""
    rng = np.random.default_rng(3)
    pose = hand_pair.random_pose(5, seed=2, spread=0.2)
    R = augment_rotations(5, kind, rng)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-6) and np.allclose(np.linalg.det(R), 1.0, atol=1e-6)
    if kind == "z":
        assert np.allclose(R[:, 2], [0, 0, 1]) and np.allclose(R[:, :, 2], [0, 0, 1])
    turned = rotate_grasps(torch.tensor(pose), torch.tensor(R)).numpy()
    a = hand_pair.forward(pose).surface_points.numpy()  # (B, 2, P, 3)
    b = hand_pair.forward(turned).surface_points.numpy()
    assert np.abs(b - np.einsum("bij,bhpj->bhpi", R, a)).max() < 2e-5
    assert np.array_equal(turned[:, 9:31], pose[:, 9:31]) and np.array_equal(turned[:, 40:], pose[:, 40:])  # joints untouched
    with pytest.raises(BimanwarpError, match="augment"):
        augment_rotations(2, "x", rng)


def test_training_with_augmentation_runs_and_normalizes_the_turned_grasps(tmp_path):
    data = toy_data()
    cfg = TrainConfig(steps=30, batch=16, n_points=64, test_fraction=0.0, ckpt_every=30, model=TINY, augment="z")
    ck = train(None, tmp_path / "ck", cfg, device="cpu", resume=False, data=data)
    assert ck["train_config"]["augment"] == "z" and np.all(np.isfinite(ck["losses"]))
    model, _ = load_checkpoint(tmp_path / "ck")
    poses = np.concatenate([d.poses for d in data])
    train(None, tmp_path / "ck0", TrainConfig(steps=1, batch=16, n_points=64, test_fraction=0.0, model=TINY), device="cpu", resume=False, data=data)
    m0, _ = load_checkpoint(tmp_path / "ck0")
    # turned about z, the x/y translations spread over both axes: their std is the pooled one, joints keep theirs
    s_aug, s0 = dict(model.named_buffers())["std"].numpy(), dict(m0.named_buffers())["std"].numpy()
    assert np.allclose(s_aug[9:31], s0[9:31], rtol=0.05) and np.allclose(s_aug[2], s0[2], rtol=0.05)
    pooled = np.sqrt(0.5 * np.mean(poses[:, 0] ** 2 + poses[:, 1] ** 2))  # x' = x cos a - y sin a, a uniform
    assert abs(s_aug[0] - pooled) < 0.1 * pooled, (s_aug[0], pooled)
    with pytest.raises(BimanwarpError, match="--augment z"):  # resuming it without the augmentation is refused
        train(None, tmp_path / "ck", replace(cfg, steps=40, augment="none"), device="cpu", data=data)
    with pytest.raises(BimanwarpError, match="augment"):
        train(None, tmp_path / "ck1", TrainConfig(steps=1, batch=4, n_points=64, test_fraction=0.0, model=TINY, augment="yaw"), device="cpu", resume=False, data=data)


def cut_and_resume(tmp_path, device, steps=30, cut=20):
    """(uninterrupted run, run cut at ``cut`` and resumed to ``steps``, its config, its data) of a tiny model."""
    data = toy_data()
    cfg = TrainConfig(steps=steps, batch=16, lr=1e-3, n_points=64, test_fraction=0.0, ckpt_every=10, model=TINY)
    full = train(None, tmp_path / "a", cfg, device=device, resume=False, data=data)
    part = train(None, tmp_path / "b", TrainConfig(**{**cfg.__dict__, "steps": cut}), device=device, resume=False, data=data)
    assert part["step"] == cut
    resumed = train(None, tmp_path / "b", cfg, device=device, resume=True, data=data)
    assert resumed["step"] == steps and len(resumed["losses"]) == steps
    return full, resumed, cfg, data


def test_checkpoint_resume_is_exact(tmp_path):
    full, resumed, cfg, data = cut_and_resume(tmp_path, "cpu")
    for key in ("model", "ema"):  # the weights and their moving average
        for k, v in full[key].items():
            torch.testing.assert_close(resumed[key][k], v, rtol=0, atol=0)
    # save -> load gives identical weights; sampling gets the average (it differs from the last weights)
    model, ck = load_checkpoint(tmp_path / "b" / "last.pt")
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, resumed["ema"][k], rtol=0, atol=0)
    assert any(not torch.equal(resumed["ema"][k], v) for k, v in resumed["model"].items())
    # without the average, the last weights
    off = train(None, tmp_path / "c", TrainConfig(**{**cfg.__dict__, "ema": 0.0}), device="cpu", resume=False, data=data)
    assert off["ema"] is None
    model, _ = load_checkpoint(tmp_path / "c")
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, off["model"][k], rtol=0, atol=0)
    # resuming it with the average on starts the average from its weights
    more = train(None, tmp_path / "c", TrainConfig(**{**cfg.__dict__, "steps": 32}), device="cpu", resume=True, data=data)
    assert more["step"] == 32 and more["ema"] is not None
    assert any(not torch.equal(more["ema"][k], v) for k, v in more["model"].items())


def test_resume_refuses_other_data_and_a_weights_only_checkpoint(tmp_path):
    """Resuming a checkpoint trained on other objects, or a weights-only one (device_run.sh's model.pt:
    no optimizer state), is refused with the way out named; --no-resume (resume=False) trains anew."""
    cfg = TrainConfig(steps=2, batch=8, lr=1e-3, n_points=64, test_fraction=0.0, ckpt_every=100, model=TINY)
    train(None, tmp_path / "a", cfg, device="cpu", resume=False, data=toy_data())
    with pytest.raises(BimanwarpError, match="trained on other data; use another --out or --no-resume"):
        train(None, tmp_path / "a", cfg, device="cpu", resume=True, data=toy_data(n_obj=2))
    ck = torch.load(tmp_path / "a" / "last.pt", weights_only=False)
    ck.pop("optim")
    torch.save(ck, tmp_path / "a" / "last.pt")
    with pytest.raises(BimanwarpError, match="weights-only checkpoint .*use --no-resume"):
        train(None, tmp_path / "a", cfg, device="cpu", resume=True, data=toy_data())
    assert train(None, tmp_path / "a", cfg, device="cpu", resume=False, data=toy_data())["step"] == 2


def test_time_budget_stops_with_a_checkpoint_and_resumes_exactly(tmp_path):
    data = toy_data()
    cfg = TrainConfig(steps=12, batch=16, lr=1e-3, n_points=64, test_fraction=0.0, ckpt_every=100, model=TINY)
    full = train(None, tmp_path / "a", cfg, device="cpu", resume=False, data=data)
    cut = train(None, tmp_path / "b", cfg, device="cpu", resume=False, data=data, max_seconds=0.0)  # spent after one step
    assert cut["step"] == 1 and load_checkpoint(tmp_path / "b" / "last.pt")[1]["step"] == 1
    resumed = train(None, tmp_path / "b", cfg, device="cpu", resume=True, data=data)
    assert resumed["step"] == 12
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=0, atol=0)


def test_cosine_learning_rate_follows_the_step_and_resumes_exactly(tmp_path):
    data = toy_data()
    cfg = TrainConfig(steps=12, batch=16, lr=1e-3, lr_final=1e-5, n_points=64, test_fraction=0.0, ckpt_every=100, model=TINY)
    full = train(None, tmp_path / "a", cfg, device="cpu", resume=False, data=data)
    last = 1e-5 + 0.5 * (1e-3 - 1e-5) * (1 + math.cos(math.pi * 11 / 12))  # the rate of the 12th step
    assert full["optim"]["param_groups"][0]["lr"] == pytest.approx(last, rel=1e-12)
    train(None, tmp_path / "b", cfg, device="cpu", resume=False, data=data, max_seconds=0.0)  # one step, then resumed
    resumed = train(None, tmp_path / "b", cfg, device="cpu", resume=True, data=data)
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=0, atol=0)
    const = train(None, tmp_path / "c", TrainConfig(**{**cfg.__dict__, "lr_final": None, "steps": 2}), device="cpu", resume=False, data=data)
    assert const["optim"]["param_groups"][0]["lr"] == 1e-3
    # resumed at a constant rate, the run takes the rate asked now, not the one the optimizer saved
    # (the cosine run's decayed last rate, or another constant one)
    for src in ("a", "c"):
        more = train(None, tmp_path / src, TrainConfig(**{**cfg.__dict__, "lr": 5e-4, "lr_final": None, "steps": 14}), device="cpu", data=data)
        assert more["step"] == 14 and more["optim"]["param_groups"][0]["lr"] == 5e-4
    with pytest.raises(BimanwarpError, match="--lr-final must be in"):  # the API checks it, not only the CLI
        train(None, tmp_path / "d", TrainConfig(**{**cfg.__dict__, "lr_final": -1e-5}), device="cpu", resume=False, data=data)


def test_training_data_follows_the_manifest(tmp_path, hand_pair):
    """A dataset folder trains on the shards its manifest lists; a stale copy beside them is not
    read, and without a manifest two shards of one object are refused (the split could put the
    object on both sides)."""
    import shutil

    from bimanwarp import dataset as D
    from bimanwarp.ddpm.train import load_training_data

    def all_ok(obj, grasps):
        return {"success": np.ones(len(grasps), bool)}

    all_ok.protocol = {"name": "all ok"}
    D.run_dataset("library:2", 2, tmp_path / "ds", steps=2, seed=0, device="cpu", validate_fn=all_ok, hands=hand_pair)
    shards = sorted((tmp_path / "ds" / "shards").glob("*.npz"))
    shutil.copy(shards[0], tmp_path / "ds" / "shards" / "zz_stale_copy.npz")
    data = load_training_data(tmp_path / "ds", n_points=32)
    assert sorted(d.name for d in data) == sorted(D.read_manifest(tmp_path / "ds")["objects"]) and len(data) == 2
    keep = shards[1].read_bytes()
    shards[1].write_bytes(shards[0].read_bytes())  # a listed shard replaced: refused, not trained on as the manifest's object
    with pytest.raises(BimanwarpError, match=f"{shards[1].name} not the shard"):
        load_training_data(tmp_path / "ds", n_points=32)
    shards[1].write_bytes(keep)
    (tmp_path / "ds" / D.MANIFEST).unlink()
    with pytest.raises(BimanwarpError, match="both hold object"):
        load_training_data(tmp_path / "ds", n_points=32)


def test_bad_checkpoints(tmp_path):
    with pytest.raises(BimanwarpError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(BimanwarpError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(BimanwarpError, match="not a bimanwarp DDPM checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    data = toy_data()
    ck = train(None, tmp_path / "c", TrainConfig(steps=2, batch=4, n_points=64, test_fraction=0.0, ckpt_every=2, model=TINY), device="cpu", resume=False, data=data)
    ck["model_config"]["widths"] = [256, 64]  # incompatible with the stored weights
    torch.save(ck, tmp_path / "bad.pt")
    with pytest.raises(BimanwarpError, match="does not match"):
        load_checkpoint(tmp_path / "bad.pt")
    for key in ("model_config", "x_dim", "model"):  # a checkpoint of the right format with a part missing
        torch.save({k: v for k, v in ck.items() if k != key}, tmp_path / "part.pt")
        with pytest.raises(BimanwarpError, match=f"lacks its '{key}' entry"):
            load_checkpoint(tmp_path / "part.pt")
    with pytest.raises(BimanwarpError, match="empty: no such folder"):
        train(tmp_path / "empty", tmp_path / "d", TrainConfig(steps=1), device="cpu")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BimanwarpError, match="no dataset shards"):
        train(tmp_path / "empty", tmp_path / "d", TrainConfig(steps=1), device="cpu")


def test_postprocess_lowers_penetration(hand_pair):
    import warp as wp

    from bimanwarp.assets import demo_scene_path
    from bimanwarp.ddpm.sample import POSTPROCESS, EnergyGuide, postprocess
    from bimanwarp.energy import Energy
    from bimanwarp.optimize import synthesize
    from bimanwarp.usd import load_scene_objects

    obj = load_scene_objects(demo_scene_path())[0]
    g = synthesize(obj, 6, steps=400, seed=0, device="cpu", hands=hand_pair)
    # perturb: push both hands 8 mm towards the object's centre, the "sample" now penetrates
    pose = g.pose.copy()
    for h in range(2):
        t = pose[:, 31 * h : 31 * h + 3]
        pose[:, 31 * h : 31 * h + 3] = t - 0.008 * t / np.linalg.norm(t, axis=1, keepdims=True)
    E = Energy(obj, hand_pair)
    before = E.terms(pose, g.contacts)["objpen"]
    assert before.mean() > 1e-3
    r = postprocess(obj, hand_pair, wp.array(pose, dtype=float, device="cpu"), POSTPROCESS)
    after = E.terms(r["pose"], r["contacts"])["objpen"]
    assert after.mean() < 0.5 * before.mean()
    # the same energy steps as guidance of the reverse chain (EnergyGuide): on the clean-grasp estimate
    guide = EnergyGuide(obj, hand_pair, t_max=50, every=10, steps=40)
    assert [t for t in range(60) if guide.applies(t)] == [0, 10, 20, 30, 40, 50]
    # DDIM's strided steps: guided where the stride passes a multiple of `every` (not only on one)
    ts = np.linspace(99, 0, 8).round().astype(int)  # 99, 85, 71, 57, 42, 28, 14, 0
    nxt = list(ts[1:]) + [-1]
    assert [int(t) for t, u in zip(ts, nxt) if guide.applies(int(t), int(u))] == [57, 42, 28, 14, 0]
    guided = guide(10, torch.tensor(pose)).numpy()
    assert guided.shape == pose.shape and guide.calls == 1
    assert E.terms(guided, g.contacts)["objpen"].mean() < 0.5 * before.mean()
    with pytest.raises(BimanwarpError, match="guidance"):
        EnergyGuide(obj, hand_pair, every=0)
    # it repairs without walking away: hands move by millimetres, not centimetres
    moved = np.linalg.norm(r["pose"][:, [0, 1, 2, 31, 32, 33]].reshape(-1, 2, 3) - pose[:, [0, 1, 2, 31, 32, 33]].reshape(-1, 2, 3), axis=2)
    assert np.median(moved) < 0.02


def test_cli_train_and_sample(tmp_path, hand_pair, short_lift, capsys):
    from bimanwarp.assets import demo_scene_path
    from bimanwarp.cli import main
    from bimanwarp.grasps import GraspSet
    from bimanwarp.optimize import selection_order, synthesize
    from bimanwarp.usd import load_scene_objects

    obj = load_scene_objects(demo_scene_path())[0]
    g = synthesize(obj, 3, steps=5, seed=0, device="cpu", hands=hand_pair)
    (tmp_path / "ds" / "shards").mkdir(parents=True)
    # mark every grasp successful for this plumbing test (no validation in the shard otherwise)
    g.save_npz(tmp_path / "ds" / "shards" / "basin.npz")
    with np.load(tmp_path / "ds" / "shards" / "basin.npz") as z:
        np.savez(tmp_path / "ds" / "shards" / "basin.npz", **{k: z[k] for k in z.files}, success=np.ones(len(g), bool))
    base = ["train-ddpm", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "ck"), "--batch", "4", "--points", "128", "--device", "cpu"]
    assert main(base + ["--steps", "4", "--ckpt-every", "2"]) == 0
    # a rerun says what it resumes and what it changes; at --steps already reached it trains nothing and rewrites nothing
    capsys.readouterr()
    mtime = (tmp_path / "ck" / "last.pt").stat().st_mtime_ns
    assert main(base + ["--steps", "4"]) == 0
    out = capsys.readouterr().out
    assert "at step 4" in out and "nothing to train" in out and (tmp_path / "ck" / "last.pt").stat().st_mtime_ns == mtime
    assert main(base[:5] + ["--batch", "2"] + base[7:] + ["--steps", "5"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "resuming" in out and "settings changed: --batch 4 -> 2" in out and load_checkpoint(tmp_path / "ck")[1]["step"] == 5
    # bad settings: one error line each, before any data is read or a step trained
    for bad, msg in ((["--ckpt-every", "0"], "--ckpt-every at least 1"), (["--points", "0"], "--points must be at least 16"),
                     (["--lr", "-1"], "--lr must be positive"), (["--device", "bogus"], "unknown or unavailable device 'bogus'")):
        assert main(base + ["--steps", "9", "--no-resume"] + bad) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (bad, err)
    assert main(["train-ddpm", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "ck0"), "--device", "cpu"]) == 2
    assert "no such folder" in capsys.readouterr().err
    # shards without validation whose grasps miss the energy thresholds: the error says by what rule none passed and what to do
    (tmp_path / "raw" / "shards").mkdir(parents=True)
    g.save_npz(tmp_path / "raw" / "shards" / "basin.npz")
    assert main(["train-ddpm", "--data", str(tmp_path / "raw"), "--out", str(tmp_path / "ck0"), "--device", "cpu", "--points", "128"]) == 2
    err = capsys.readouterr().err
    assert "0 of 3 pass by energy thresholds" in err and "--validate" in err, err
    # --widths: another denoiser; resuming a checkpoint of another size is refused with the difference named
    wide = ["train-ddpm", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "ckw"), "--steps", "2", "--batch", "4", "--points", "128",
            "--device", "cpu", "--widths", "96,96,96"]
    assert main(wide) == 0
    assert load_checkpoint(tmp_path / "ckw")[1]["model_config"]["widths"] == (96, 96, 96)
    assert main(["sample", "--ckpt", str(tmp_path / "ckw"), "--n", "2", "--sampler", "ddim", "--ddim-steps", "2", "--post-steps", "0",
                 "--device", "cpu", "--out", str(tmp_path / "w.usda")]) == 0  # sampling builds the recorded model
    assert main(wide[:-1] + ["64,32"]) == 2 and main(wide[:-1] + ["96,x"]) == 2
    assert main(wide + ["--no-resume", "--lr-final", "1e-3"]) == 2  # above --lr (2e-4): refused before training
    assert main(wide + ["--no-resume", "--lr", "1e-3", "--lr-final", "1e-5"]) == 0
    assert load_checkpoint(tmp_path / "ckw")[1]["train_config"]["lr_final"] == 1e-5
    with pytest.raises(BimanwarpError, match=r"another model \(widths \(96, 96, 96\) \(asked: \(512, 256, 128\)\)"):
        train(tmp_path / "ds", tmp_path / "ckw", TrainConfig(steps=3, batch=4, n_points=128), device="cpu")
    out = tmp_path / "s.usda"
    assert main(["sample", "--ckpt", str(tmp_path / "ck"), "--n", "3", "--sampler", "ddim", "--ddim-steps", "5",
                 "--post-steps", "3", "--device", "cpu", "--out", str(out)]) == 0
    s = GraspSet.load_npz(out.with_suffix(".npz"))
    assert len(s) == 3 and s.meta["sampler"] == "ddim" and s.meta["post_steps"] == 3
    # without the post-process: contacts from the nearest candidates, energy evaluated once
    assert main(["sample", "--ckpt", str(tmp_path / "ck"), "--n", "2", "--sampler", "ddim", "--ddim-steps", "3",
                 "--post-steps", "0", "--device", "cpu", "--out", str(out)]) == 0
    s = GraspSet.load_npz(out.with_suffix(".npz"))
    assert len(s) == 2 and s.meta["post_steps"] == 0 and np.all(np.isfinite(s.energy))
    # --oversample 4 --select-by fc: the same 4 samples as --n 4, of which the best by selection_order is kept; --validate
    common = ["sample", "--ckpt", str(tmp_path / "ck"), "--sampler", "ddim", "--ddim-steps", "3", "--post-steps", "2", "--device", "cpu"]
    assert main(common + ["--n", "4", "--out", str(tmp_path / "all.usda")]) == 0
    assert main(common + ["--n", "1", "--oversample", "4", "--select-by", "fc", "--validate", "--out", str(out)]) == 0
    every, best = GraspSet.load_npz(tmp_path / "all.npz"), GraspSet.load_npz(out.with_suffix(".npz"))
    assert best.meta["selection"] == {"candidates": 4, "kept": 1, "by": "fc"}
    order = selection_order(every.energy, every.terms, "fc")[:1]
    np.testing.assert_allclose(best.pose, every.pose[order], rtol=1e-5, atol=1e-6)
    with np.load(out.with_suffix(".npz")) as z:
        assert z["valid_success"].shape == (1,) and z["valid_reason"].shape == (1,)
    # --select-by check: those of the 4 that pass the validator's geometric check first, then by E_fc
    from bimanwarp.optimize import geometric_check

    assert main(common + ["--n", "2", "--oversample", "2", "--select-by", "check", "--out", str(out)]) == 0
    chk = GraspSet.load_npz(out.with_suffix(".npz"))
    passed = geometric_check(chk.object_model(), hand_pair, every.pose)
    order = np.sort(selection_order(every.energy, every.terms, "check", passed)[:2])
    np.testing.assert_allclose(chk.pose, every.pose[order], rtol=1e-5, atol=1e-6)
    assert chk.meta["selection"] == {"candidates": 4, "kept": 2, "by": "check", "candidates_passed": int(passed.sum()),
                                     "kept_passed": int(passed[order].sum())}
    assert main(common + ["--n", "2", "--oversample", "0.5", "--out", str(out)]) == 2
    assert main(common + ["--n", "2", "--post-temperature", "0", "--out", str(out)]) == 2
    assert main(common + ["--n", "2", "--post-temperature", "0.05", "--out", str(out)]) == 0
    assert GraspSet.load_npz(out.with_suffix(".npz")).meta["post_temperature"] == 0.05
    # --guide T_MAX,EVERY,STEPS: DDIM's timesteps 999, 749, 500, 250, 0 -> the guide runs at 250 and 0 (every 250, t <= 300)
    assert main(common[:5] + ["--ddim-steps", "5"] + common[7:] + ["--n", "2", "--guide", "300,250,2", "--out", str(out)]) == 0
    assert GraspSet.load_npz(out.with_suffix(".npz")).meta["guide"] == {"t_max": 300, "every": 250, "steps": 2, "calls": 2}
    for bad in ("200,20", "200,0,10", "a,b,c"):
        assert main(common + ["--n", "2", "--guide", bad, "--out", str(out)]) == 2
    assert main(["sample", "--ckpt", str(tmp_path / "nope"), "--device", "cpu", "--out", str(out)]) == 2
    # --ddim-steps without --sampler ddim would be ignored: refused, as is a DDIM chain of no steps
    capsys.readouterr()
    for bad in (["--ddim-steps", "5"], ["--sampler", "ddim", "--ddim-steps", "0"]):
        assert main(["sample", "--ckpt", str(tmp_path / "ck"), "--device", "cpu", "--out", str(out)] + bad) == 2
        assert "--ddim-steps" in capsys.readouterr().err


def test_bench_train_times_the_training_loop():
    """tools/bench_train.py: one JSON line, one result per batch size, from the real train() loop."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    tool = Path(__file__).resolve().parents[1] / "tools" / "bench_train.py"
    out = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--batch", "4,8", "--steps", "4", "--warmup", "1",
                          "--log-every", "1", "--objects", "2", "--points", "32"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["benchmark"] == "bench_train" and [r["batch"] for r in res["results"]] == [4, 8]
    assert all(r["widths"] == [512, 256, 128] for r in res["results"])  # the default denoiser
    assert all(r["steps_per_s"] > 0 and abs(r["grasps_per_s"] - r["batch"] * r["steps_per_s"]) < 1e-6 * r["grasps_per_s"]
               for r in res["results"])
    bad = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--steps", "12", "--warmup", "3"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--warmup must be" in bad.stderr
    two = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--batch", "4", "--steps", "3", "--warmup", "1", "--log-every", "1",
                          "--objects", "2", "--points", "32", "--widths", "32,16;48,48"], capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, two.stderr[-2000:]
    assert [r["widths"] for r in json.loads(two.stdout.strip().splitlines()[-1])["results"]] == [[32, 16], [48, 48]]
    bad = subprocess.run([sys.executable, str(tool), "--device", "cpu", "--widths", "32,-1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "widths must be positive" in bad.stderr


def test_postprocess_study_tool(tmp_path):
    """tools/postprocess_study.py: one JSON line, a row per sigma with a result per variant; a bad
    variant is refused before any work. (The grasps are 5-step ones marked successful by a stand-in
    validator; the tool's own lift test decides their outcome.)"""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from bimanwarp import dataset as D

    def all_ok(obj, grasps):
        return {"success": np.ones(len(grasps), bool)}

    all_ok.protocol = {"name": "all ok"}
    D.run_dataset("library:basin_000", 2, tmp_path / "ds", steps=5, seed=0, device="cpu", validate_fn=all_ok)
    tool = Path(__file__).resolve().parents[1] / "tools" / "postprocess_study.py"
    args = [sys.executable, str(tool), "--data", str(tmp_path / "ds"), "--object", "basin_000", "--n", "1", "--device", "cpu"]
    out = subprocess.run(args + ["--sigma", "0.05", "--variant", "base", "--variant", "steps=3,pen=200"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["tool"] == "postprocess_study" and res["grasps"] == 1 and [r["sigma"] for r in res["results"]] == [0.05]
    r, = res["results"]
    assert r["noise_translation_mm"] > 0 and 0 <= r["raw_success"] <= 1
    assert [v["variant"] for v in r["variants"]] == [{}, {"steps": 3, "pen": 200.0}]
    assert all(0 <= v["success"] <= v["held"] <= 1 and sum(v["reasons"].values()) == 1 and v["moved_mm"] >= 0 for v in r["variants"])
    bad = subprocess.run(args + ["--variant", "nope=1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "is not KEY=VALUE" in bad.stderr


class _ConstGuide:
    """Replaces the clean-grasp estimate with a fixed grasp at the steps it applies to."""

    def __init__(self, x, when):
        self.x, self.when, self.ts = x, when, []

    def applies(self, t, t_next=None):
        return self.when(t)

    def __call__(self, t, x0):
        assert x0.shape == self.x.shape
        self.ts.append(t)
        return self.x.clone()


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_guide_hook_sets_the_clean_estimate(sampler):
    """A guide that always answers c makes every chain end at c; one that never applies changes nothing."""
    torch.manual_seed(0)
    m = TINY.build()
    m.set_normalization(np.full(62, 0.3), np.full(62, 2.0))
    pts = torch.randn(64, 3) * 0.1
    c = torch.linspace(-1, 1, 62).repeat(5, 1)
    g = _ConstGuide(c, lambda t: True)
    x = m.sample(pts, 5, sampler=sampler, steps=10, generator=torch.Generator().manual_seed(0), guide=g)
    assert torch.allclose(x, c, atol=1e-4), float((x - c).abs().max())
    assert g.ts[-1] == 0 and len(g.ts) == (TINY.T if sampler == "ddpm" else 10)
    plain = m.sample(pts, 5, sampler=sampler, steps=10, generator=torch.Generator().manual_seed(0))
    never = _ConstGuide(c, lambda t: False)
    assert torch.equal(m.sample(pts, 5, sampler=sampler, steps=10, generator=torch.Generator().manual_seed(0), guide=never), plain)
    assert never.ts == []


# ----------------------------------------------------------------------------- the CVAE baseline
TINY_CVAE = replace(TINY, kind="cvae", latent_dim=8)


def test_cvae_shapes_and_negative_elbo():
    from bimanwarp.ddpm.cvae import GraspCVAE

    torch.manual_seed(0)
    m = ModelConfig(kind="cvae").build()
    assert isinstance(m, GraspCVAE) and m.kind == "cvae" and m.latent_dim == 64
    pts = torch.randn(2, 300, 3) * 0.1
    x = m.sample(pts[0], 3)
    assert x.shape == (3, 62) and torch.isfinite(x).all()
    assert m.reconstruct(torch.randn(5, 62), pts[0]).shape == (5, 62)
    with pytest.raises(BimanwarpError, match="diffusion chain"):
        m.sample(pts[0], 3, guide=object())
    # the loss is the per-dimension negative ELBO: with the encoder's mean and variance fixed by hand it is
    # (1/2 ||x_hat - x||^2 + KL) / x_dim, the KL of N(mu, sigma^2) against N(0, 1) in closed form
    x0 = torch.randn(4, 62)
    cond = m.cond(m.features(pts[:1].expand(4, -1, -1)))
    mu, logvar = torch.full((4, 64), 0.3), torch.full((4, 64), math.log(0.25))
    m.encode = lambda z0, c: (mu, logvar)
    m.kl_weight = 1.0
    torch.manual_seed(1)
    lat = mu + 0.5 * torch.randn_like(mu)
    rec = 0.5 * ((m.dec(lat, cond) - m.normalize(x0)) ** 2).sum(1)
    kl = 64 * (math.log(1 / 0.5) + (0.25 + 0.09) / 2 - 0.5)
    torch.manual_seed(1)
    assert m.loss(x0, pts[:1].expand(4, -1, -1)).item() == pytest.approx(((rec + kl) / 62).mean().item(), rel=1e-5)
    with pytest.raises(BimanwarpError, match="latent_dim"):
        ModelConfig(kind="cvae", latent_dim=0).build()
    with pytest.raises(BimanwarpError, match="unknown model kind"):
        ModelConfig(kind="gan").build()


def test_tiny_cvae_learns_each_objects_grasps(tmp_path):
    """Trained on the toy set: the loss falls, the grasps come back through encoder and decoder, and
    samples from the prior land near this object's grasps, not the other objects'."""
    data = toy_data()
    cfg = TrainConfig(steps=600, batch=64, lr=2e-3, n_points=64, test_fraction=0.0, ckpt_every=600, model=TINY_CVAE)
    ck = train(None, tmp_path / "ck", cfg, device="cpu", resume=False, data=data)
    L = ck["losses"]
    assert np.mean(L[:20]) > 5 * np.mean(L[-50:]), (np.mean(L[:20]), np.mean(L[-50:]))
    model, ck2 = load_checkpoint(tmp_path / "ck")
    assert model.kind == "cvae" and ck2["model_config"]["kind"] == "cvae"
    cloud, own = torch.tensor(data[0].points), data[0].poses
    others = np.concatenate([d.poses for d in data[1:]])
    spread = np.linalg.norm(own[:, None] - own[None], axis=2)[np.triu_indices(4, 1)].min()
    back = model.reconstruct(torch.tensor(own), cloud).numpy()
    assert np.linalg.norm(back - own, axis=1).max() < 0.25 * spread
    torch.manual_seed(0)
    x = model.sample(cloud, 32).numpy()
    d_own = np.linalg.norm(x[:, None] - own[None], axis=2).min(1)
    d_other = np.linalg.norm(x[:, None] - others[None], axis=2).min(1)
    assert np.median(d_own) < 0.5 * np.median(d_other), (np.median(d_own), np.median(d_other))


def test_cvae_checkpoint_resumes_exactly_and_refuses_another_kind(tmp_path):
    data = toy_data()
    cfg = TrainConfig(steps=20, batch=16, lr=1e-3, n_points=64, test_fraction=0.0, ckpt_every=10, model=TINY_CVAE)
    full = train(None, tmp_path / "a", cfg, device="cpu", resume=False, data=data)
    train(None, tmp_path / "b", TrainConfig(**{**cfg.__dict__, "steps": 10}), device="cpu", resume=False, data=data)
    resumed = train(None, tmp_path / "b", cfg, device="cpu", resume=True, data=data)
    assert resumed["step"] == 20
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=0, atol=0)
    with pytest.raises(BimanwarpError, match=r"another model \(kind cvae \(asked: ddpm\)"):
        train(None, tmp_path / "b", TrainConfig(**{**cfg.__dict__, "model": replace(TINY_CVAE, kind="ddpm", latent_dim=64)}),
              device="cpu", resume=True, data=data)


def test_checkpoint_without_the_kind_field_is_a_ddpm(tmp_path):
    """Checkpoints written before ModelConfig had kind / latent_dim / kl_weight load and resume as DDPM."""
    data = toy_data()
    cfg = TrainConfig(steps=4, batch=8, n_points=64, test_fraction=0.0, ckpt_every=4, model=TINY)
    ck = train(None, tmp_path / "old", cfg, device="cpu", resume=False, data=data)
    for k in ("kind", "latent_dim", "kl_weight"):
        del ck["model_config"][k]
    torch.save(ck, tmp_path / "old" / "last.pt")
    model, _ = load_checkpoint(tmp_path / "old")
    assert model.kind == "ddpm"
    assert train(None, tmp_path / "old", TrainConfig(**{**cfg.__dict__, "steps": 6}), device="cpu", resume=True, data=data)["step"] == 6
    ck["model_config"]["kind"] = "gan"
    torch.save(ck, tmp_path / "gan.pt")
    with pytest.raises(BimanwarpError, match="not one this version builds"):
        load_checkpoint(tmp_path / "gan.pt")


def test_cli_samples_the_cvae(tmp_path, capsys):
    from bimanwarp.cli import main
    from bimanwarp.grasps import GraspSet

    data = toy_data(n_obj=1)
    ck = train(None, tmp_path / "ck", TrainConfig(steps=2, batch=4, n_points=64, test_fraction=0.0, ckpt_every=2, model=TINY_CVAE),
               device="cpu", resume=False, data=data)
    assert ck["model_config"]["kind"] == "cvae"
    out = tmp_path / "s.usda"
    common = ["sample", "--ckpt", str(tmp_path / "ck"), "--n", "2", "--post-steps", "1", "--device", "cpu", "--out", str(out)]
    assert main(common) == 0
    s = GraspSet.load_npz(out.with_suffix(".npz"))
    assert len(s) == 2 and s.meta["sampler"] == "cvae" and s.meta["ddim_steps"] is None
    assert main(common + ["--guide", "300,250,2"]) == 2  # guidance needs a diffusion chain
    capsys.readouterr()
    assert main(["train-ddpm", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "x"), "--kl-weight", "2"]) == 2
    assert "settings of --model cvae" in "".join(capsys.readouterr())
