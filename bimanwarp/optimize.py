"""MALA over the grasp energy (paper Sec. III-B), with every step on the device.

One step: RMSProp statistics of the batch-mean squared gradient -> Langevin proposal (and
contact switching) -> energy and gradient of the proposal (wp.Tape) -> per-grasp Metropolis
accept/reject -> step counter. Schedules read the step counter on the device, so on CUDA the
whole step is captured once as a CUDA graph and replayed; the host syncs only when it asks
for statistics. A proposal whose energy, pose or gradient is not finite is rejected (and
counted), so a NaN never enters the batch; a grasp whose *initial* energy is not finite takes
the first finite proposal. With ``MalaConfig.hard_penetration`` > 0, a proposal that takes the
self- or inter-hand penetration term above that limit (and above its current value) is
rejected as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .config import DEFAULT, SELECT_BY, MalaConfig
from .energy import Energy
from .errors import BimanwarpError
from .grasps import ENERGY_TERMS
from .kernels import mala as K


@wp.kernel
def _hold_frozen(pose: wp.array2d(dtype=float), frozen: wp.array(dtype=int), new_pose: wp.array2d(dtype=float)):
    """Proposal entries the energy ignores (a parked hand) stay at the current pose."""
    b, k = wp.tid()
    if frozen[k] != 0:
        new_pose[b, k] = pose[b, k]


@dataclass
class StepStats:
    step: int
    mean_energy: float
    accept_rate: float  # since the previous stats
    rejected_nonfinite: int  # in total
    temperature: float
    step_size: float


class MalaOptimizer:
    def __init__(self, energy: Energy, pose: np.ndarray, contacts: np.ndarray, cfg: MalaConfig = DEFAULT.mala, seed: int = 0, use_graph: bool | None = None):
        self.energy, self.cfg, self.seed = energy, cfg, int(seed) % (2**30)
        d = self.device = energy.device
        hp = energy.hands
        B, D = pose.shape
        self.batch = B
        self.n_candidates = hp.n_points("contact_candidates")

        def dev_array(x, dtype, np_dtype, requires_grad=False):  # numpy, or a Warp array (e.g. from wp.from_torch)
            if isinstance(x, wp.array):
                a = wp.empty(x.shape, dtype=dtype, device=d, requires_grad=requires_grad)
                wp.copy(a, x)
                return a
            return wp.array(np.asarray(x, np_dtype), dtype=dtype, device=d, requires_grad=requires_grad)

        self.pose = dev_array(pose, float, np.float32)
        self.grad = wp.zeros((B, D), dtype=float, device=d)
        self.contacts = dev_array(contacts, int, np.int32)
        self.energy_cur = wp.full(B, np.inf, dtype=float, device=d)
        self.terms = wp.zeros((B, len(ENERGY_TERMS)), dtype=float, device=d)
        self.new_pose = dev_array(pose, float, np.float32, requires_grad=True)
        self.new_contacts = dev_array(contacts, int, np.int32)
        self.buf = energy.allocate(B, requires_grad=True)
        self.ones = wp.ones(B, dtype=float, device=d)
        # RMSProp statistics: one row for the batch (the public code's) or one per chain
        rows = B if cfg.rmsprop_per_chain else 1
        self.mean_sq = wp.zeros((rows, D), dtype=float, device=d)
        self.ema = wp.zeros((rows, D), dtype=float, device=d)
        self.ema_hat = wp.zeros((rows, D), dtype=float, device=d)
        self.step_counter = wp.zeros(1, dtype=int, device=d)
        self.accepted = wp.zeros(1, dtype=int, device=d)
        self.nonfinite = wp.zeros(1, dtype=int, device=d)
        self.steps_done = 0
        #: terms under MalaConfig.hard_penetration: self- and inter-hand penetration
        self.hard_cols = wp.array([ENERGY_TERMS.index(t) for t in cfg.hard_terms], dtype=int, device=d)
        # pose entries the energy ignores (single-hand mode: the parked hand) never move: their
        # gradient is 0, so RMSProp's v is 0 and the Langevin noise there would be huge
        fz = energy.frozen_dims() if hasattr(energy, "frozen_dims") else None
        self.frozen = None if fz is None else wp.array(np.asarray(fz, np.int32), dtype=int, device=d)
        self._graph = None
        self.use_graph = (wp.get_device(d).is_cuda if use_graph is None else use_graph)
        self._evaluate_proposal()
        self._accept(force=1)

    # -- pieces of a step
    def _evaluate_proposal(self) -> None:
        tape = wp.Tape()
        with tape:
            self.energy.evaluate(self.new_pose, self.new_contacts, self.buf)
        tape.backward(grads={self.buf.total: self.ones})
        self._tape = tape

    def _accept(self, force: int) -> None:
        c = self.cfg
        wp.launch(K.metropolis, dim=self.batch, inputs=[
            self.energy_cur, self.buf.total, self.terms, self.buf.terms, self.pose, self.new_pose, self.grad, self.new_pose.grad,
            self.contacts, self.new_contacts, self.step_counter, self.seed, c.temperature, c.temp_decay, c.temp_period, force,
            self.hard_cols, float(c.hard_penetration), self.accepted, self.nonfinite], device=self.device)
        self._tape.zero()

    def _step_body(self) -> None:
        c, d, B, hp = self.cfg, self.device, self.batch, self.energy.hands
        D = self.pose.shape[1]
        inv = 1.0 if c.rmsprop_per_chain else 1.0 / B
        wp.launch(K.batch_mean_square, dim=(B, D), inputs=[self.grad, inv], outputs=[self.mean_sq], device=d)
        wp.launch(K.rmsprop_update, dim=self.ema.shape, inputs=[self.mean_sq, c.mu, self.step_counter], outputs=[self.ema, self.ema_hat], device=d)
        wp.launch(K.langevin_proposal, dim=(B, D), inputs=[
            self.pose, self.grad, self.ema_hat, self.step_counter, self.seed, c.step_size, c.step_decay, c.step_period,
            c.temperature, c.temp_decay, c.temp_period, c.noise, hp.hand_dim, hp.joint_lower_wp, hp.joint_upper_wp,
            int(c.clamp_joints)], outputs=[self.new_pose], device=d)
        if self.frozen is not None:
            wp.launch(_hold_frozen, dim=(B, D), inputs=[self.pose, self.frozen], outputs=[self.new_pose], device=d)
        wp.launch(K.switch_contacts, dim=self.contacts.shape, inputs=[
            self.contacts, self.step_counter, self.seed, c.temp_decay, c.temp_period, c.switch_prob, c.switch_max,
            self.n_candidates], outputs=[self.new_contacts], device=d)
        self._evaluate_proposal()
        self._accept(force=0)
        wp.launch(K.advance, dim=1, inputs=[self.step_counter], device=d)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            if self._graph is not None:
                wp.capture_launch(self._graph)
            elif self.use_graph and self.steps_done > 0:
                try:
                    with wp.ScopedCapture(device=self.device) as cap:
                        self._step_body()
                except Exception as e:  # keep going without a graph rather than fail the run
                    import warnings

                    warnings.warn(f"CUDA graph capture failed ({e}); running the MALA steps without a graph", stacklevel=2)
                    self.use_graph = False
                    self._step_body()
                else:
                    self._graph = cap.graph
                    wp.capture_launch(self._graph)
            else:
                self._step_body()  # the first step loads every module before any capture
            self.steps_done += 1

    def keep(self, idx) -> None:
        """Go on with the chains ``idx`` only (in that order): pose, contacts, current energy and
        gradient are cut to them; RMSProp statistics and the step counter carry over, so the
        schedules continue where they were. A captured CUDA graph is dropped and recaptured."""
        idx = np.asarray(idx, dtype=np.int64)
        if idx.ndim != 1 or len(idx) < 1 or idx.min() < 0 or idx.max() >= self.batch:
            raise ValueError(f"keep: indices must be in [0, {self.batch})")
        d, B = self.device, len(idx)

        def cut(a: wp.array, requires_grad: bool = False) -> wp.array:
            return wp.array(a.numpy()[idx], dtype=a.dtype, device=d, requires_grad=requires_grad)

        self.new_pose, self.new_contacts = cut(self.pose, requires_grad=True), cut(self.contacts)
        self.pose, self.grad, self.contacts = cut(self.pose), cut(self.grad), cut(self.contacts)
        self.energy_cur, self.terms = cut(self.energy_cur), cut(self.terms)
        if self.cfg.rmsprop_per_chain:
            self.mean_sq, self.ema, self.ema_hat = cut(self.mean_sq), cut(self.ema), cut(self.ema_hat)
        self.buf = self.energy.allocate(B, requires_grad=True)
        self.ones = wp.ones(B, dtype=float, device=d)
        self.batch = B
        self._graph = None

    # -- host side
    def stats(self) -> StepStats:
        c, k = self.cfg, self.steps_done
        e = self.energy_cur.numpy()
        acc = int(self.accepted.numpy()[0])
        self.accepted.zero_()
        window = max(1, k - getattr(self, "_last_stats_step", 0))
        self._last_stats_step = k
        finite = np.isfinite(e)
        return StepStats(
            step=k,
            mean_energy=float(e[finite].mean()) if finite.any() else float("nan"),
            accept_rate=acc / (window * self.batch),
            rejected_nonfinite=int(self.nonfinite.numpy()[0]),
            temperature=c.temperature * c.temp_decay ** ((k - 1) // c.temp_period if k else 0),
            step_size=c.step_size * c.step_decay ** ((k - 1) // c.step_period if k else 0),
        )

    def run(self, steps: int, callback=None, every: int = 50) -> None:
        """Run ``steps`` steps; ``callback(StepStats)`` every ``every`` steps (the only host syncs)."""
        if int(every) < 1:
            raise BimanwarpError(f"report every must be at least 1 step, got {every}")
        self._last_stats_step = self.steps_done
        done = 0
        while done < steps:
            n = min(every, steps - done)
            self.step(n)
            done += n
            if callback is not None:
                callback(self.stats())

    def result(self) -> dict[str, np.ndarray]:
        t = self.terms.numpy().copy()
        out = {"pose": self.pose.numpy().copy(), "contacts": self.contacts.numpy().copy(), "energy": self.energy_cur.numpy().copy()}
        out["terms"] = {name: t[:, i] for i, name in enumerate(ENERGY_TERMS)}
        return out


def clean_mask(terms: dict[str, np.ndarray], thresholds=DEFAULT.thresholds) -> np.ndarray:
    """Grasps whose E_fc, E_dis and E_objpen are below the paper's thresholds."""
    return (terms["fc"] < thresholds.fc) & (terms["dis"] < thresholds.dis) & (terms["objpen"] < thresholds.pen)


def candidate_count(n: int, oversample: float) -> int:
    """Chains (or samples) drawn for ``n`` returned grasps at ``oversample`` K: ceil(K n)."""
    if not (np.isfinite(oversample) and oversample >= 1):
        raise BimanwarpError(f"oversample must be a finite number >= 1, got {oversample}")
    return n if oversample == 1.0 else int(np.ceil(n * oversample - 1e-9))


def selection_order(energy: np.ndarray, terms: dict[str, np.ndarray], by: str = "energy", passed: np.ndarray | None = None) -> np.ndarray:
    """Chain indices, best first, for the oversampling cut (``MalaConfig.select_by``): "energy" by
    total energy, "fc" by E_fc, "check" the chains with ``passed`` True (:func:`geometric_check`)
    first, each group by E_fc. Non-finite chains come last either way; ties keep the original order."""
    bad = ~np.isfinite(energy)
    key = energy if by == "energy" else terms["fc"]
    bad = bad | ~np.isfinite(key)
    if by != "check":
        return np.lexsort((np.where(bad, np.inf, key), bad))
    if passed is None or len(passed) != len(energy):
        raise ValueError("selection_order(by='check') needs passed: one bool per chain")
    return np.lexsort((np.where(bad, np.inf, key), ~np.asarray(passed, bool), bad))


def geometric_check(obj, hands, pose: np.ndarray, cfg=None) -> np.ndarray:
    """(B,) bool: the grasps that pass the validator's geometric checks -- penetration total <=
    ``cfg.max_total`` and clearance <= ``cfg.contact_distance`` (``cfg``: a
    :class:`~bimanwarp.config.PenetrationCheck`, default the paper protocol's) -- the same
    :class:`~bimanwarp.validate.PenetrationChecker` that validation runs, no simulation. A
    non-finite pose fails."""
    from .config import DEFAULT_VALIDATION
    from .validate import PenetrationChecker

    cfg = cfg or DEFAULT_VALIDATION.penetration
    pose = np.asarray(pose, np.float32)
    ok = np.all(np.isfinite(pose), axis=1)
    out = np.zeros(len(pose), bool)
    if ok.any():
        out[ok] = PenetrationChecker(obj, hands, cfg)(pose[ok]).passes(cfg)
    return out


def synthesize(obj, batch: int, steps: int | None = None, seed: int = 0, device: str | None = None, cfg=DEFAULT,
               hands=None, callback=None, every: int = 50, history: list | None = None, hand_mode: str = "both"):
    """Initialize and optimize ``batch`` bimanual grasps of ``obj``; returns a :class:`GraspSet`.

    ``hand_mode`` "right" / "left": single-hand grasps (the DexGraspNet-style baselines) -- the
    same initialization draws, the other hand parked (:func:`bimanwarp.init.park_hand`) and
    excluded from the energy (:class:`~bimanwarp.energy.Energy`), so it never moves.
    ``meta["hand_mode"]`` records it.

    ``cfg.mala.oversample`` K > 1 (default 2): ceil(K batch) chains start and, after
    ``cfg.mala.select_step`` steps (default None: all of them), only the ``batch`` best by
    ``cfg.mala.select_by`` (default E_fc) go on
    (:func:`selection_order`, :meth:`MalaOptimizer.keep`); ``meta["selection"]`` records the
    candidates, the step, the criterion and the highest kept energy. ``meta["chains"]``: each
    returned grasp's chain among the ``ceil(K batch)`` started (its initialization draw; chains
    whose result is not finite are left out), which :func:`uni2bim` pairs the hands by.

    ``callback(StepStats)`` runs every ``every`` steps; ``history`` (a list) receives
    ``(step, mean total, {term: mean})`` at the same moments.
    """
    from dataclasses import asdict, replace

    from . import __version__
    from .errors import BimanwarpError
    from .grasps import GraspSet
    from . import init as init_mod
    from .hand import HandPair

    steps = cfg.mala.steps if steps is None else int(steps)
    if batch < 1:
        raise BimanwarpError(f"--batch must be at least 1, got {batch}")
    if steps < 0:
        raise BimanwarpError(f"--steps must be >= 0, got {steps}")
    hands = hands or HandPair(device=device)
    energy = Energy(obj, hands, cfg.energy, seed=seed, hand_mode=hand_mode)
    k = float(cfg.mala.oversample)
    if not k >= 1.0 or not (cfg.mala.select_step is None or cfg.mala.select_step >= 0):
        raise BimanwarpError(f"oversample must be >= 1 and select_step >= 0, got {cfg.mala.oversample} and {cfg.mala.select_step}")
    if cfg.mala.select_by not in SELECT_BY:
        raise BimanwarpError(f"select_by must be one of {', '.join(SELECT_BY)}, got {cfg.mala.select_by!r}")
    n_start = candidate_count(batch, k)
    pose, contacts = init_mod.initialize(obj, hands, n_start, seed=seed, cfg=cfg.init, hand_mode=hand_mode)
    opt = MalaOptimizer(energy, pose, contacts, cfg.mala, seed=seed)

    def on_stats(st: StepStats):
        if history is not None:
            t = opt.terms.numpy()
            history.append((st.step, st.mean_energy, {n: float(t[:, i].mean()) for i, n in enumerate(ENERGY_TERMS)}))
        if callback is not None:
            callback(st)

    if history is not None:
        on_stats(opt.stats())
    selection = None
    chains = np.arange(n_start)  # each chain's initialization draw
    if n_start > batch:
        first = steps if cfg.mala.select_step is None else min(int(cfg.mala.select_step), steps)
        opt.run(first, on_stats, every=every)
        e = opt.energy_cur.numpy()
        e = np.where(np.isfinite(e), e, np.inf)
        t = opt.terms.numpy()
        passed = geometric_check(obj, hands, opt.pose.numpy()) if cfg.mala.select_by == "check" else None
        order = selection_order(e, {n: t[:, i] for i, n in enumerate(ENERGY_TERMS)}, cfg.mala.select_by, passed)[:batch]
        chains = np.sort(order)
        opt.keep(chains)  # the kept chains in their original order
        selection = _selection_record(e, order, n_start, first, cfg.mala.select_by, passed)
    opt.run(steps - opt.steps_done, on_stats, every=every)
    r = opt.result()
    st = opt.stats()
    keep = np.isfinite(r["energy"]) & np.all(np.isfinite(r["pose"]), axis=1)
    meta = {
        "bimanwarp": __version__, "seed": seed, "steps": steps, "batch": batch, "device": hands.device,
        "rejected_nonfinite": st.rejected_nonfinite, "dropped_nonfinite": int((~keep).sum()),
        "config": asdict(replace(cfg, mala=replace(cfg.mala, steps=steps))),  # the steps run (the argument), not the default
        "chains": chains[keep].tolist(),
    }
    if hand_mode != "both":  # bimanual meta unchanged
        meta["hand_mode"] = hand_mode
    if selection is not None:
        meta["selection"] = selection
    g = GraspSet.from_object(obj, r["pose"][keep], r["contacts"][keep], r["energy"][keep], {k: v[keep] for k, v in r["terms"].items()}, meta)
    return g


def _selection_record(e: np.ndarray, order: np.ndarray, candidates: int, at_step: int, by: str, passed) -> dict:
    """``meta["selection"]`` of an oversampling cut that kept ``order`` (indices into ``e``)."""
    rec = {"candidates": candidates, "kept": len(order), "at_step": at_step, "by": by,
           "energy_cutoff": float(e[order].max()), "candidate_max_energy": float(e.max())}
    if passed is not None:
        rec.update(candidates_passed=int(passed.sum()), kept_passed=int(passed[order].sum()))
    return rec


def keep_best(obj, gs, n: int, cfg=DEFAULT, hands=None):
    """The oversampling cut made afterwards: the ``n`` grasps of ``gs`` best by
    ``cfg.mala.select_by`` (:func:`selection_order`), in chain order, with the ``meta`` that
    :func:`synthesize` with ``cfg`` (its ``oversample``, ``select_step`` None) writes -- an uncut
    run of ``ceil(K n)`` chains (``oversample`` 1) cut here is that run (the same draws and steps)."""
    import json
    from dataclasses import asdict, replace

    from .hand import HandPair

    if len(gs) <= n:
        return gs
    e = np.where(np.isfinite(gs.energy), gs.energy, np.inf)
    passed = geometric_check(obj, hands or HandPair(device="cpu"), gs.pose) if cfg.mala.select_by == "check" else None
    order = selection_order(e, gs.terms, cfg.mala.select_by, passed)[:n]
    out = gs.select(np.sort(order))
    chains = gs.meta.get("chains", list(range(len(gs))))
    run = replace(cfg, mala=replace(cfg.mala, steps=int(gs.meta.get("steps", cfg.mala.steps))))  # the steps gs ran, as synthesize records
    out.meta.update(batch=n, config=json.loads(json.dumps(asdict(run))), chains=[chains[i] for i in np.sort(order)])  # as GraspSet stores it
    out.meta["selection"] = _selection_record(e, order, int(gs.meta.get("batch", len(gs))), int(gs.meta.get("steps", 0)),
                                              cfg.mala.select_by, passed)
    return out


def uni2bim(obj, right, left, hands=None, cfg=DEFAULT, device: str | None = None, n: int | None = None):
    """The Uni2Bim baseline: a right-only and a left-only :class:`GraspSet` of ``obj`` (each
    optimized alone with the single-hand energy, ``synthesize(..., hand_mode=...)``) placed
    together, with no joint optimization.

    The hands are paired by initialization draw (``meta["chains"]``: chain i's right hand started
    on one side of the object and its left hand on the other, as in a bimanual batch); sets
    without that record pair grasp i with grasp i. ``n``: keep the ``n`` pairs best by
    ``cfg.mala.select_by`` over the two hands' own energies (the sum of their E_fc, or of their
    totals for "energy"; "check": pairs whose hands both pass :func:`geometric_check` alone
    first), in chain order -- the oversampling cut made on pairs, so a pair is never split.

    pose = [right hand of ``right`` | left hand of ``left``], contacts likewise; ``energy`` /
    ``terms`` are the *bimanual* energy of the combined pose (E_bimpen included), for the record
    only; ``meta["chains"]`` the pairs' draws.
    """
    from .grasps import GraspSet
    from .hand import HandPair

    hands = hands or HandPair(device=device)
    cr, cl = right.meta.get("chains"), left.meta.get("chains")
    pair_cut = None
    if cr is not None and cl is not None:
        chains, ir, il = np.intersect1d(np.asarray(cr, int), np.asarray(cl, int), assume_unique=True, return_indices=True)
    else:
        chains = ir = il = np.arange(min(len(right), len(left)))
    if n is not None and len(ir) > n:
        by = cfg.mala.select_by
        key = (right.energy[ir] + left.energy[il]) if by == "energy" else (right.terms["fc"][ir] + left.terms["fc"][il])
        passed = None
        if by == "check":
            passed = geometric_check(obj, hands, right.pose[ir]) & geometric_check(obj, hands, left.pose[il])
        key = np.asarray(key, np.float64)
        best = np.sort(selection_order(key, {"fc": key}, by, passed)[:n])
        pair_cut = {"candidates": int(len(ir)), "kept": int(n), "by": by}
        chains, ir, il = chains[best], ir[best], il[best]
    hd, nc = hands.hand_dim, right.contacts.shape[1] // 2
    pose = np.concatenate([right.pose[ir, :hd], left.pose[il, hd:]], axis=1).astype(np.float32)
    contacts = np.concatenate([right.contacts[ir, :nc], left.contacts[il, nc:]], axis=1).astype(np.int32)
    if len(pose):
        e = Energy(obj, hands, cfg.energy).terms(pose, contacts)
        energy, terms = e["total"], {k: e[k] for k in ENERGY_TERMS}
    else:
        energy, terms = np.zeros(0, np.float32), {k: np.zeros(0, np.float32) for k in ENERGY_TERMS}
    meta = {**right.meta, "hand_mode": "uni2bim", "seed_left": left.meta.get("seed"), "steps_left": left.meta.get("steps"),
            "chains": np.asarray(chains).tolist(), "batch": int(len(pose))}
    if pair_cut is not None:  # the pairs' own oversampling cut
        meta["pair_selection"] = pair_cut
    return GraspSet.from_object(obj, pose, contacts, energy, terms, meta)
