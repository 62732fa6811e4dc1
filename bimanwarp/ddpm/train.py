"""Training BimanGrasp-DDPM on dataset shards, with an object-level split and resumable checkpoints."""

from __future__ import annotations

import hashlib
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..config import AUGMENTS, MODEL_KINDS
from ..errors import BimanwarpError
from .base import GraspModel
from .cvae import GraspCVAE
from .diffusion import GraspDiffusion, Schedule

CKPT_FORMAT = "bimanwarp.ddpm/1"


@dataclass(frozen=True)
class ModelConfig:
    feature_dim: int = 1024
    #: denoiser block widths (ddpm); the CVAE's encoder blocks (its decoder's in reverse)
    widths: tuple[int, ...] = (512, 256, 128)
    point_widths: tuple[int, ...] = (64, 128)
    T: int = 1000  #: diffusion steps; beta linear in [beta_start, beta_end]
    beta_start: float = 1e-4
    beta_end: float = 0.02
    #: one of MODEL_KINDS: "ddpm" (:class:`GraspDiffusion`) or "cvae" (the paper's CVAE baseline,
    #: :class:`GraspCVAE`); a checkpoint made before the field existed is "ddpm"
    kind: str = "ddpm"
    latent_dim: int = 64  #: cvae: latent dimensions
    kl_weight: float = 1.0  #: cvae: weight of the KL term of the negative ELBO

    def build(self, x_dim: int = 62) -> GraspModel:
        if self.kind == "cvae":
            return GraspCVAE(x_dim, self.feature_dim, tuple(self.widths), tuple(self.point_widths), self.latent_dim, self.kl_weight)
        if self.kind != "ddpm":
            raise BimanwarpError(f"unknown model kind {self.kind!r} (one of {', '.join(MODEL_KINDS)})")
        return GraspDiffusion(x_dim, Schedule(self.T, self.beta_start, self.beta_end), self.feature_dim, tuple(self.widths), tuple(self.point_widths))

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """From a checkpoint's ``model_config`` (lists back to tuples; fields it lacks take their defaults)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def parse_widths(text: str) -> tuple[int, ...]:
    """``"1024,1024,1024"`` -> (1024, 1024, 1024): the denoiser's block widths (``ModelConfig.widths``)."""
    try:
        w = tuple(int(x) for x in text.split(","))
    except ValueError:
        w = ()
    if not w or min(w) < 1:
        raise BimanwarpError(f"widths must be positive integers, comma-separated (e.g. 512,256,128), got {text!r}")
    return w


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20000
    batch: int = 256
    lr: float = 2e-4
    #: cosine decay of the learning rate from ``lr`` at step 0 to ``lr_final`` at ``steps``
    #: (None: ``lr`` throughout); set ``steps`` to the run's real length when using it
    lr_final: float | None = None
    n_points: int = 2048  #: object surface points per cloud
    test_fraction: float = 0.25  #: objects held out (paper: 75 % / 25 %)
    ckpt_every: int = 1000
    seed: int = 0
    amp: bool = False  #: bfloat16 autocast on CUDA
    #: Exponential moving average of the weights (decay per step, warmed up as
    #: min(ema, (1 + step) / (10 + step))); sampling uses the average. 0 = off.
    ema: float = 0.999
    #: draw each batch element's object uniformly, then one of its grasps (objects with many
    #: successful grasps do not crowd out the others); False: uniform over all grasps
    balance_objects: bool = True
    #: steps between host reads of the loss (``progress`` is called for each step of the window
    #: then); the GPU runs ahead in between
    log_every: int = 10
    #: rotation augmentation: each step, every object drawn is turned, with its grasps, by a random
    #: rotation about its z axis ("z") or in SO(3) ("so3"); "none" trains on the data as synthesized.
    #: The energy does not depend on the object's orientation, so a turned grasp is as good; the model
    #: has to read where the hands go from the points instead of recognizing one cloud.
    augment: str = "none"
    model: ModelConfig = field(default_factory=ModelConfig)


@dataclass
class ObjectGrasps:
    name: str
    points: np.ndarray  # (N, 3) surface points, object frame, metres
    poses: np.ndarray  # (G, 62) grasps used for training (successful ones)
    source: str


def augment_rotations(n: int, kind: str, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) random rotations for :attr:`TrainConfig.augment` (identity for "none")."""
    if kind == "none":
        return np.broadcast_to(np.eye(3, dtype=np.float32), (n, 3, 3)).copy()
    if kind == "z":
        a = rng.uniform(0.0, 2.0 * np.pi, n)
        c, s = np.cos(a), np.sin(a)
        R = np.zeros((n, 3, 3))
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
        return R.astype(np.float32)
    if kind == "so3":
        from ..hand import random_rotations

        return random_rotations(n, rng).astype(np.float32)
    raise BimanwarpError(f"--augment must be one of {', '.join(AUGMENTS)}, got {kind!r}")


def rotate_grasps(x: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Grasps (B, 2 * (9 + J)) turned about the object frame's origin by R (B, 3, 3): each hand's
    translation t -> R t and rotation columns a -> R a (its matrix R_h -> R R_h); joints unchanged."""
    per = x.shape[1] // 2
    parts = []
    for h in range(2):
        o = h * per
        v = x[:, o:o + 9].reshape(-1, 3, 3)  # rows: t, first column, second column
        parts += [(v @ R.transpose(1, 2)).reshape(-1, 9), x[:, o + 9:o + per]]
    return torch.cat(parts, dim=1)


def _successful(path: Path) -> tuple[object, np.ndarray, str]:
    from ..grasps import GraspSet
    from ..optimize import clean_mask

    g = GraspSet.load_npz(path)
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        for k in ("success", "valid_success", "validation_success"):
            if k in keys:
                return g, np.asarray(z[k], dtype=bool), f"validation ({k})"
    return g, clean_mask(g.terms), "energy thresholds (no validation in the shard)"


def load_training_data(data_dir: str | Path, n_points: int = 2048, seed: int = 0) -> list[ObjectGrasps]:
    """Successful grasps of every shard under ``data_dir``: those its ``manifest.json`` lists (a
    ``bimanwarp dataset`` folder: a stale shard that the manifest does not list is not trained on, as
    evaluation does not read it), or without a manifest every ``shards/*.npz`` or ``*.npz``."""
    import trimesh

    from ..dataset import MANIFEST, read_manifest, shard_replaced

    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise BimanwarpError(f"{data_dir}: no such folder (a `bimanwarp dataset --out` folder)")
    if (data_dir / MANIFEST).is_file():
        recs = read_manifest(data_dir)["objects"]
        files = [data_dir / recs[n]["shard"] for n in sorted(recs)]
        bad = [f.name for n, f in zip(sorted(recs), files) if shard_replaced(data_dir, recs[n])]
        if bad:  # changed or replaced since the dataset wrote them: not trained on as what the manifest says they are
            raise BimanwarpError(f"{data_dir}: {', '.join(bad)} not the shard(s) the manifest recorded (sha256 mismatch); "
                                 "`bimanwarp dataset verify` lists them, rerunning the dataset command redoes them")
    else:
        files = sorted(data_dir.glob("shards/*.npz")) or sorted(data_dir.glob("*.npz"))
    if not files:
        raise BimanwarpError(f"{data_dir}: no dataset shards (*.npz) found")
    out, where, counted = [], {}, {}
    for f in files:
        g, ok, source = _successful(f)
        n_ok, n_all = counted.get(source, (0, 0))
        counted[source] = (n_ok + int(ok.sum()), n_all + len(ok))
        if g.object_name in where:  # one name, two shards: the object split could put it on both sides
            raise BimanwarpError(f"{data_dir}: {f.name} and {where[g.object_name].name} both hold object {g.object_name!r}")
        where[g.object_name] = f
        if ok.sum() == 0:
            continue
        m = trimesh.Trimesh(g.object_vertices, g.object_faces, process=False)
        pts, _ = trimesh.sample.sample_surface(m, n_points, seed=seed)
        out.append(ObjectGrasps(g.object_name, np.asarray(pts, np.float32), g.pose[ok], source))
    if not out:
        how = "; ".join(f"{n_ok} of {n_all} pass by {src}" for src, (n_ok, n_all) in counted.items())
        raise BimanwarpError(f"{data_dir}: the shards hold no successful grasps to train on ({how}); make the dataset with "
                             "--validate (the lift test decides), or more --steps so that grasps meet the energy thresholds")
    return out


def split_objects(names: list[str], test_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Deterministic object-level split (hash of name and seed): (train, test)."""
    key = lambda n: hashlib.sha256(f"{seed}:{n}".encode()).hexdigest()  # noqa: E731
    order = sorted(names, key=key)
    n_test = int(round(test_fraction * len(order))) if len(order) > 1 else 0
    return sorted(order[n_test:]), sorted(order[:n_test])


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def checkpoint_file(ckpt: str | Path) -> Path:
    """The checkpoint file of ``ckpt``: the file itself, or a folder's ``last.pt``."""
    p = Path(ckpt)
    return p / "last.pt" if p.is_dir() else p


def load_checkpoint(ckpt: str | Path, device: str = "cpu") -> tuple[GraspModel, dict]:
    """(model, checkpoint dict) from a checkpoint file or folder (its ``last.pt``)."""
    p = checkpoint_file(ckpt)
    if not p.is_file():
        raise BimanwarpError(f"no checkpoint at {ckpt} (expected a .pt file or a folder with last.pt)")
    try:
        ck = torch.load(p, map_location=device, weights_only=False)
    except Exception as e:
        raise BimanwarpError(f"{p}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise BimanwarpError(f"{p}: not a bimanwarp DDPM checkpoint (format {ck.get('format') if isinstance(ck, dict) else type(ck).__name__!r}, expected {CKPT_FORMAT!r})")
    try:
        mc = ModelConfig.from_dict(ck["model_config"])
        model = mc.build(ck["x_dim"]).to(device)
    except (TypeError, BimanwarpError) as e:
        raise BimanwarpError(f"{p}: checkpoint's model configuration is not one this version builds ({e})") from None
    except KeyError as e:
        raise BimanwarpError(f"{p}: checkpoint lacks its {e.args[0]!r} entry") from None
    try:
        model.load_state_dict(ck["model"])
    except KeyError:
        raise BimanwarpError(f"{p}: checkpoint lacks its 'model' entry") from None
    except RuntimeError as e:
        raise BimanwarpError(f"{p}: checkpoint does not match its model configuration ({str(e).splitlines()[0]})") from None
    if ck.get("ema") is not None:  # sampling uses the weight average when the run kept one
        model.load_state_dict(ck["ema"])
    model.eval()
    return model, ck


def train(data_dir: str | Path, out_dir: str | Path, cfg: TrainConfig = TrainConfig(), device: str | None = None,
          resume: bool = True, progress=None, data: list[ObjectGrasps] | None = None, max_seconds: float | None = None) -> dict:
    """Train (or resume) and return the final checkpoint dict. ``progress(step, loss)`` for every
    step, called in groups every ``cfg.log_every`` steps (when the losses are read back).

    ``max_seconds``: a wall-clock budget for this call's steps; when it is spent the run stops
    after the current step and writes the checkpoint (a later call resumes from it).
    """
    t_start = time.perf_counter()
    if cfg.lr_final is not None and not 0 <= cfg.lr_final <= cfg.lr:
        raise BimanwarpError(f"--lr-final must be in [0, --lr = {cfg.lr}], got {cfg.lr_final}")
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = data if data is not None else load_training_data(data_dir, cfg.n_points, cfg.seed)
    names = [d.name for d in data]
    train_names, test_names = split_objects(names, cfg.test_fraction, cfg.seed)
    train_set = [d for d in data if d.name in train_names]
    if not train_set:
        raise BimanwarpError("no training objects left after the split")
    poses = np.concatenate([d.poses for d in train_set]).astype(np.float32)
    obj_of = np.concatenate([np.full(len(d.poses), i) for i, d in enumerate(train_set)])
    counts = np.array([len(d.poses) for d in train_set], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    x_dim = poses.shape[1]

    torch.manual_seed(cfg.seed)
    model = cfg.model.build(x_dim).to(device)
    model.set_normalization(poses.mean(0), poses.std(0))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    ema = [p.detach().clone() for p in model.parameters()] if cfg.ema > 0 else None
    rng = np.random.default_rng(cfg.seed)
    if cfg.augment != "none":  # normalize (augment_rotations refuses an unknown kind here, before any step) by the statistics of the turned grasps the model is trained on
        k = max(1, 20000 // len(poses))
        idx = np.repeat(np.arange(len(poses)), k)
        Rs = torch.from_numpy(augment_rotations(len(idx), cfg.augment, np.random.default_rng(cfg.seed + 1)))
        turned = rotate_grasps(torch.from_numpy(poses[idx]), Rs).numpy()
        model.set_normalization(turned.mean(0), turned.std(0))
    step, losses, loaded = 0, [], None
    last = out / "last.pt"
    if resume and last.exists():
        _, ck = load_checkpoint(last, "cpu")  # RNG states must stay CPU tensors; load_state_dict moves the rest to the device
        if ck["train_objects"] != train_names or ck["x_dim"] != x_dim:
            raise BimanwarpError(f"{last}: checkpoint was trained on other data; use another --out or --no-resume")
        mine = asdict(cfg.model)
        theirs = asdict(ModelConfig.from_dict(ck["model_config"]))
        if theirs != mine:
            diff = ", ".join(f"{k} {theirs.get(k)} (asked: {v})" for k, v in mine.items() if theirs.get(k) != v)
            raise BimanwarpError(f"{last}: checkpoint has another model ({diff}); pass the same model settings, another --out or --no-resume")
        if ck["train_config"].get("augment", "none") != cfg.augment:
            raise BimanwarpError(f"{last}: checkpoint was trained with --augment {ck['train_config'].get('augment', 'none')} (asked: {cfg.augment}); "
                                 "pass the same, another --out or --no-resume")
        if "optim" not in ck:
            raise BimanwarpError(f"{last}: a weights-only checkpoint (for sampling); training cannot resume from it, use --no-resume")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optim"])
        for g in opt.param_groups:  # the rate asked now (a cosine schedule sets its own each step), not the one saved
            g["lr"] = cfg.lr
        if ema is not None:  # a checkpoint without an average (made before it existed, or with ema 0) starts one from its weights
            src = ck["ema"] if ck.get("ema") is not None else ck["model"]
            ema = [src[n].detach().to(p.device, p.dtype, copy=True) for n, p in model.named_parameters()]  # loaded on the CPU: to the model's device
        step, losses = ck["step"], list(ck["losses"])
        torch.set_rng_state(ck["torch_rng"])
        if device.startswith("cuda") and ck.get("cuda_rng") is not None:  # timesteps and noise are drawn on the GPU there
            torch.cuda.set_rng_state(ck["cuda_rng"], device)
        rng.bit_generator.state = ck["numpy_rng"]
        loaded = ck
    model.train()
    pts_t = torch.tensor(np.stack([d.points for d in train_set]), device=device)
    poses_t = torch.tensor(poses, device=device)

    def ema_state() -> dict | None:
        if ema is None:
            return None
        sd = {k: v.clone() for k, v in model.state_dict().items()}  # buffers (normalization, schedule) as the model's
        sd.update({n: e.clone() for (n, _), e in zip(model.named_parameters(), ema)})
        return sd

    def checkpoint() -> dict:
        ck = {
            "format": CKPT_FORMAT, "model": model.state_dict(), "ema": ema_state(), "optim": opt.state_dict(), "step": step, "losses": losses,
            "x_dim": x_dim, "model_config": asdict(cfg.model), "train_config": asdict(cfg),
            "train_objects": train_names, "test_objects": test_names, "n_train_grasps": int(len(poses)),
            "torch_rng": torch.get_rng_state(), "numpy_rng": rng.bit_generator.state,
            "cuda_rng": torch.cuda.get_rng_state(device) if device.startswith("cuda") else None,
        }
        _atomic_save(ck, last)
        return ck

    use_amp = cfg.amp and device.startswith("cuda")
    cuda = device.startswith("cuda")

    def to_device(a: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(a)
        # pinned + non_blocking: the copy is queued behind the running step instead of waiting for it
        return t.pin_memory().to(device, non_blocking=True) if cuda else t.to(device)

    pending: list[torch.Tensor] = []  # this window's losses, still on the device

    def flush() -> None:
        """One host sync per ``log_every`` steps: the window's losses to ``losses`` and ``progress``."""
        if not pending:
            return
        vals = torch.stack(pending).float().tolist()
        first = step - len(vals) + 1
        pending.clear()
        for i, v in enumerate(vals):
            losses.append(v)
            if progress is not None:
                progress(first + i, v)

    # a resumed checkpoint already at cfg.steps (its data, model and settings checked above): returned as loaded, not rewritten
    ck = loaded if step >= cfg.steps else None
    while step < cfg.steps:
        if cfg.balance_objects:
            o = rng.integers(0, len(train_set), cfg.batch)
            sel = starts[o] + (rng.random(cfg.batch) * counts[o]).astype(np.int64)
        else:
            sel = rng.integers(0, len(poses), cfg.batch)
        # each object's cloud is encoded once per step (unique on the host: no device sync)
        objs, which = np.unique(obj_of[sel], return_inverse=True)
        x0, pts, which_t = poses_t[to_device(sel)], pts_t[to_device(objs)], to_device(which.astype(np.int64))
        if cfg.augment != "none":  # one rotation per object drawn, shared by its grasps in the batch
            R = to_device(augment_rotations(len(objs), cfg.augment, rng))
            pts, x0 = pts @ R.transpose(1, 2), rotate_grasps(x0, R[which_t])
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
            loss = model.loss(x0, pts, which_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.lr_final is not None:
            lr_t = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1.0 + math.cos(math.pi * step / cfg.steps))  # step < steps here
            for g in opt.param_groups:
                g["lr"] = lr_t
        opt.step()
        step += 1
        if ema is not None:
            with torch.no_grad():
                torch._foreach_lerp_(ema, [p.detach() for p in model.parameters()], 1.0 - min(cfg.ema, (1 + step) / (10 + step)))
        pending.append(loss.detach())
        out_of_time = max_seconds is not None and time.perf_counter() - t_start >= max_seconds
        save = step % cfg.ckpt_every == 0 or step == cfg.steps or out_of_time
        if save or step % cfg.log_every == 0:  # the loop ends only on a save step: nothing is left pending
            flush()
        if save:
            ck = checkpoint()
            plot_losses(losses, out / "loss.png")
        if out_of_time:
            break
    return ck if ck is not None else checkpoint()


def plot_losses(losses: list[float], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    x = np.arange(1, len(losses) + 1)
    ax.plot(x, losses, lw=0.5, alpha=0.4, label="per step")
    w = max(1, len(losses) // 50)
    if len(losses) >= w:
        ax.plot(x[w - 1 :], np.convolve(losses, np.ones(w) / w, mode="valid"), lw=1.5, label=f"mean of {w}")
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel("loss (ddpm: eps-loss; cvae: negative ELBO)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
