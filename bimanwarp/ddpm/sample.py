"""Sampling grasps for a new object, then the energy post-process (reusing the Warp energy + MALA).

Post-process (paper Sec. III-D): each hand's 4 contacts are the candidates nearest the object
surface for the sampled pose; then ``POSTPROCESS.steps`` (100) MALA steps of the synthesis energy
at temperature 1e-3 and step size 5e-4 (decaying as in synthesis), contacts fixed, joints clamped:
low enough that it repairs penetration and contact without walking away from the sample.
Torch and Warp exchange the poses on the device through ``wp.from_torch`` / ``wp.to_torch``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch
import warp as wp

from ..config import DEFAULT, MalaConfig
from ..errors import BimanwarpError
from .train import load_checkpoint

#: The post-process's MALA; ``select_by`` is the oversampling cut of :func:`sample_grasps` (``--oversample K``): "check",
#: the candidates passing the validator's penetration/contact check first, then lowest E_fc -- samples of unseen objects
#: fail by penetration, which E_fc does not rank (README "BimanGrasp-DDPM": 24.2 % held out by "fc", 44.5 % by "energy",
#: 50.0 % by "check" at K = 4, against 23.4 % with every sample kept; CPU model, 8 held-out objects).
POSTPROCESS = replace(DEFAULT.mala, steps=100, step_size=5e-4, temperature=1e-3, switch_prob=0.0, select_by="check")


def nearest_contacts(obj, hands, pose: wp.array, n_per_hand: int = 4, energy_cfg=DEFAULT.energy) -> wp.array:
    """(B, 2n) int32: per hand the n contact candidates nearest their E_dis target (the energy's
    measure: sphere gap or candidate point distance, ``energy_cfg.contact_model``, aimed
    ``energy_cfg.preload`` into the object)."""
    from ..energy import contact_geometry

    name, radius = contact_geometry(hands, energy_cfg.contact_model)
    st = hands.forward(pose, points=(name,))
    cand = getattr(st, name)
    B, _, C = cand.shape
    d, _, _ = obj.signed_distance_wp(cand.flatten())
    dist = wp.to_torch(d).reshape(B, 2, C)
    dist = (dist - torch.from_numpy(radius).to(dist.device) + energy_cfg.preload).abs()
    idx = dist.topk(n_per_hand, dim=2, largest=False).indices.reshape(B, 2 * n_per_hand).to(torch.int32)
    return wp.from_torch(idx.contiguous())


def _repair(energy, pose: wp.array, cfg: MalaConfig, seed: int):
    """Contacts from the nearest candidates, then ``cfg.steps`` MALA steps of ``energy``; the optimizer."""
    from ..optimize import MalaOptimizer

    contacts = nearest_contacts(energy.obj, energy.hands, pose, energy_cfg=energy.cfg)
    opt = MalaOptimizer(energy, pose, contacts, cfg, seed=seed)
    opt.run(cfg.steps)
    return opt


def postprocess(obj, hands, pose: wp.array, cfg: MalaConfig = POSTPROCESS, seed: int = 0, energy_cfg=DEFAULT.energy, energy=None):
    """Contacts from the nearest candidates, then ``cfg.steps`` low-temperature MALA steps
    (``energy``: an :class:`~bimanwarp.energy.Energy` of ``obj`` built with ``energy_cfg`` and ``seed``, reused)."""
    from ..energy import Energy

    if energy is None:
        energy = Energy(obj, hands, energy_cfg, seed=seed)
    return _repair(energy, pose, cfg, seed).result()


class EnergyGuide:
    """Energy guidance of the reverse chain (``GraspDiffusion.sample(guide=...)``): at every
    ``every``-th step from ``t_max`` down to 0, ``steps`` post-process MALA steps (contacts: the
    nearest candidates) on the model's estimate of the clean grasp, so that the rest of the chain
    denoises from a grasp the energy has already pushed out of the object."""

    def __init__(self, obj, hands, t_max: int = 200, every: int = 20, steps: int = 10, cfg: MalaConfig = POSTPROCESS,
                 energy_cfg=DEFAULT.energy, seed: int = 0):
        from ..energy import Energy

        if t_max < 0 or every < 1 or steps < 1:
            raise BimanwarpError(f"guidance needs t_max >= 0, every >= 1, steps >= 1; got {t_max}, {every}, {steps}")
        self.hands, self.seed = hands, int(seed)
        self.t_max, self.every, self.steps = int(t_max), int(every), int(steps)
        self.cfg = replace(cfg, steps=self.steps)
        self.energy = Energy(obj, hands, energy_cfg, seed=seed)
        self.calls = 0

    def applies(self, t: int, t_next: int | None = None) -> bool:
        """Whether the step from ``t`` to ``t_next`` (default ``t - 1``: one DDPM step) passes a
        guided timestep, a multiple of ``every`` at most ``t_max`` in (t_next, t] -- so DDIM's
        strided timesteps are guided as often as the full chain."""
        lo = t - 1 if t_next is None else t_next
        top = min(t, self.t_max)
        return top > lo and (top // self.every) * self.every > lo

    def __call__(self, t: int, x: torch.Tensor) -> torch.Tensor:
        pose = wp.from_torch(x.float().contiguous(), dtype=wp.float32)
        if str(pose.device) != str(self.hands.device):
            pose = wp.clone(pose, device=self.hands.device)
        opt = _repair(self.energy, pose, self.cfg, self.seed + 7919 * (t + 1))
        self.calls += 1
        return wp.to_torch(opt.pose).to(x.device).clone()


def sample_grasps(obj, n: int, ckpt, device: str | None = None, sampler: str = "ddpm", ddim_steps: int = 50, seed: int = 0,
                  post: MalaConfig | None = POSTPROCESS, hands=None, energy_cfg=DEFAULT.energy, oversample: float = 1.0,
                  select_by: str = POSTPROCESS.select_by, guide: dict | None = None):
    """``n`` grasps of ``obj`` from a trained checkpoint (+ post-process unless ``post`` is None).

    Returns (GraspSet, timings dict). ``sampler``: "ddpm" = the full T-step ancestral chain,
    "ddim" = deterministic DDIM on ``ddim_steps`` timesteps (a CVAE checkpoint decodes in one
    pass: ``meta["sampler"]`` is then "cvae"). ``oversample`` K > 1: ceil(K n)
    samples are drawn and post-processed, and the n best by ``select_by`` (as synthesis's
    oversampling cut, :func:`bimanwarp.optimize.selection_order`) are returned;
    ``meta["selection"]`` records it. ``guide``: keyword arguments of :class:`EnergyGuide`
    (``t_max``, ``every``, ``steps``): energy guidance of the reverse chain; ``meta["guide"]``.
    """
    from ..config import SELECT_BY
    from ..device import resolve_device
    from ..energy import Energy
    from ..grasps import ENERGY_TERMS, GraspSet
    from ..hand import HandPair
    from ..optimize import candidate_count, geometric_check, selection_order

    if n < 1:
        raise BimanwarpError(f"--n must be at least 1, got {n}")
    if not oversample >= 1:  # also NaN (inf: candidate_count below)
        raise BimanwarpError(f"--oversample must be >= 1, got {oversample:g}")
    if select_by not in SELECT_BY:
        raise BimanwarpError(f"--select-by must be one of {', '.join(SELECT_BY)}, got {select_by!r}")
    n_out, n = n, candidate_count(n, oversample)
    wdev = resolve_device(device)
    tdev = wdev if wdev.startswith("cuda") else "cpu"  # torch and Warp name CUDA devices alike ("cuda:0")
    model, ck = load_checkpoint(ckpt, tdev)
    if model.kind == "cvae":  # one decoder pass: no chain to choose or guide
        if guide is not None:
            raise BimanwarpError("energy guidance (--guide) steers a diffusion chain; this checkpoint is a CVAE")
        sampler = "cvae"
    hands = hands or HandPair(device=wdev)
    if model.x_dim != hands.pose_dim:
        raise BimanwarpError(f"checkpoint predicts {model.x_dim}-D grasps, this hand pair needs {hands.pose_dim}")
    pts, _ = obj.surface_points(ck["train_config"]["n_points"], seed=seed)
    g = torch.Generator(device=tdev).manual_seed(seed)
    t0 = time.perf_counter()
    guider = None if guide is None else EnergyGuide(obj, hands, energy_cfg=energy_cfg, seed=seed, **guide)
    x = model.sample(torch.tensor(pts, dtype=torch.float32, device=tdev), n, sampler=sampler, steps=ddim_steps, generator=g, guide=guider)
    if tdev != "cpu":
        torch.cuda.synchronize(tdev)
    t_sample = time.perf_counter() - t0
    pose = wp.from_torch(x.contiguous(), dtype=wp.float32)
    if str(pose.device) != wdev:
        pose = wp.clone(pose, device=wdev)
    t1 = time.perf_counter()
    if post is not None:
        r = postprocess(obj, hands, pose, post, seed=seed, energy_cfg=energy_cfg, energy=None if guider is None else guider.energy)
        pose_np, contacts, energy, terms = r["pose"], r["contacts"], r["energy"], r["terms"]
    else:
        contacts = nearest_contacts(obj, hands, pose, energy_cfg=energy_cfg).numpy()
        pose_np = pose.numpy()
        t = Energy(obj, hands, energy_cfg).terms(pose_np, contacts)
        energy, terms = t["total"], {k: t[k] for k in ENERGY_TERMS}
    wp.synchronize_device(wdev)
    t_post = time.perf_counter() - t1
    finite = keep = np.isfinite(energy) & np.all(np.isfinite(pose_np), axis=1)
    selection = None
    if n > n_out:
        energy = np.where(finite, energy, np.nan)  # a non-finite pose ranks last
        passed = geometric_check(obj, hands, pose_np) if select_by == "check" else None
        order = selection_order(energy, {k: np.asarray(v) for k, v in terms.items()}, select_by, passed)[:n_out]
        keep = finite & np.isin(np.arange(n), order)
        selection = {"candidates": n, "kept": int(keep.sum()), "by": select_by}
        if passed is not None:
            selection.update(candidates_passed=int(passed.sum()), kept_passed=int(passed[keep].sum()))
    meta = {"sampler": sampler, "ddim_steps": ddim_steps if sampler == "ddim" else None, "seed": seed, "device": wdev,
            "post_steps": post.steps if post is not None else 0, "post_temperature": post.temperature if post is not None else None,
            "post_step_size": post.step_size if post is not None else None, "checkpoint_step": ck["step"],
            "dropped_nonfinite": int((~finite).sum())}
    if selection is not None:
        meta["selection"] = selection
    if guider is not None:
        meta["guide"] = {"t_max": guider.t_max, "every": guider.every, "steps": guider.steps, "calls": guider.calls}
    gs = GraspSet.from_object(obj, pose_np[keep], np.asarray(contacts)[keep], np.asarray(energy)[keep], {k: np.asarray(v)[keep] for k, v in terms.items()}, meta)
    return gs, {"sample_s": t_sample, "postprocess_s": t_post, "grasps_per_s": n_out / (t_sample + t_post)}
