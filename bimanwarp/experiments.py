"""The paper's experiments: the diversity metric (per-joint entropy) and the validation sweeps.

Sweeps (each writes ``<out>/<name>.csv`` and ``<out>/<name>.png`` and returns a markdown table
with the paper's numbers alongside; nothing is fitted to them):

* :func:`run_density_sweep` (``density``): the same synthesized bimanual grasps validated at
  rho = 500 / 2500 / 5000 kg/m^3 (synthesis does not depend on density or friction);
* :func:`run_friction_sweep` (``friction``): the same grasps at mu = 0.5 ... 3.0;
* :func:`run_baselines` (``baselines``): bimanual vs right-only vs left-only (the same energy over
  one hand, DexGraspNet-style; the other hand parked far away) vs Uni2Bim (the right-only and
  left-only grasps i paired, no joint optimization), all under the same protocol;
* :func:`run_diameter_sweep` (``diameter``): objects scaled to 0.1 ... 0.7 m (7 bins), bimanual
  vs left-only vs right-only.

All at diameter 0.2 m unless said otherwise; objects from any source
:func:`bimanwarp.library.load_objects` takes (``"library:N"``, a folder, a mesh, a stage); object
``name``'s grasps use seed :func:`bimanwarp.dataset.object_seed` ``(seed, name)`` (the same
stream as a dataset run), the same seed for every hand mode.

**Resume.** A sweep keeps what it finishes under ``<out>/work/``: each object's synthesized grasp
set per hand mode (a :class:`~bimanwarp.grasps.GraspSet` ``.npz``) and each validation's
per-grasp outcome, written atomically as they finish. Rerunning the same command loads them
instead of recomputing, so an interrupted sweep continues where it stopped. A file is used only
under its key -- SHA-256 of the object's content (:func:`bimanwarp.library.object_hash`), hand
mode, grasp count, steps, seed, device, the full synthesis config and bimanwarp's version (for
an outcome: the poses validated and the protocol) -- and an unreadable one is redone.
``resume=False`` (``--no-resume``) recomputes everything and overwrites the files.
"""

from __future__ import annotations

import numpy as np

from .config import DEFAULT, DIVERSITY
from .errors import BimanwarpError


def joint_entropy(q, lower, upper, bins: int = DIVERSITY.bins) -> tuple[float, float]:
    """Diversity of a grasp set as ``(H_mean, H_std)`` of its per-joint entropies (nats).

    Definition (fixed; BimanGrasp reports 4.39 +- 0.47 for its dataset):

    * ``q`` is (N, J) joint angles -- for bimanual grasps the 44 joints of both hands
      (:func:`grasp_joints`), each hand's joints counted as separate joints;
    * joint j's range ``[lower[j], upper[j]]`` is cut into ``bins`` (100) equal-width bins; a
      value outside the range counts in the nearest end bin, a value equal to ``upper[j]`` in
      the last bin;
    * ``H_j = -sum_k p_jk ln p_jk`` with ``p_jk`` the fraction of the N grasps in bin k
      (``0 ln 0 = 0``), so ``0 <= H_j <= ln(bins)`` (= 4.605 for 100 bins, reached by a set
      uniform over the bins);
    * ``H_mean`` and ``H_std`` are the mean and the population standard deviation (ddof = 0) of
      ``H_j`` over the J joints.

    A joint with ``upper == lower`` has every sample in one bin (H_j = 0).
    """
    h = joint_entropies(*_checked_joints(q, lower, upper, bins))
    return float(h.mean()), float(h.std())


def _checked_joints(q, lower, upper, bins):
    """:func:`joint_entropy`'s input, checked: ``(q (N, J) float64, lower (J,), upper (J,), bins)``."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] == 0 or q.shape[1] == 0:
        raise BimanwarpError(f"joint_entropy needs an (N, J) array with N, J > 0, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise BimanwarpError("joint_entropy: joint angles contain NaN or inf")
    lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (q.shape[1],))
    hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (q.shape[1],))
    if np.any(hi < lo):
        raise BimanwarpError("joint_entropy: an upper limit is below its lower limit")
    bins = int(bins)
    if bins < 1:
        raise BimanwarpError(f"joint_entropy: bins must be >= 1, got {bins}")
    return q, lo, hi, bins


def joint_entropies(q, lower, upper, bins: int = DIVERSITY.bins) -> np.ndarray:
    """The per-joint entropies ``H_j`` (J,) of :func:`joint_entropy` (checked input assumed)."""
    q = np.asarray(q, dtype=np.float64)
    lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (q.shape[1],))
    hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (q.shape[1],))
    width = np.where(hi > lo, hi - lo, 1.0)
    k = np.clip(np.floor((q - lo) / width * bins), 0, bins - 1).astype(np.int64)  # (N, J)
    counts = np.zeros((q.shape[1], bins))
    np.add.at(counts, (np.broadcast_to(np.arange(q.shape[1]), k.shape), k), 1.0)
    p = counts / q.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.sum(np.where(p > 0, p * np.log(p), 0.0), axis=1)


def grasp_joints(pose, hand_dim: int | None = None) -> np.ndarray:
    """The (N, 44) joint angles of (N, 62) bimanual poses: ``pose[:, 9:31]`` (right) and
    ``pose[:, 40:62]`` (left) -- each hand's ``t (3) | rot6d (6) | q (22)``."""
    if hand_dim is None:
        from .assets import load_hand_spec

        hand_dim = load_hand_spec().pose_dim
    p = np.asarray(pose)
    if p.ndim != 2 or p.shape[1] != 2 * hand_dim:
        raise BimanwarpError(f"grasp_joints needs (N, {2 * hand_dim}) poses, got {p.shape}")
    return np.concatenate([p[:, 9:hand_dim], p[:, hand_dim + 9 :]], axis=1)


def diversity(grasps, bins: int = DIVERSITY.bins) -> tuple[float, float]:
    """``(H_mean, H_std)`` of a :class:`~bimanwarp.grasps.GraspSet` (or (N, 62) poses) over the 44
    joints, with the Shadow Hand's joint limits (shared by both hands); see :func:`joint_entropy`."""
    spec, lo, hi = _bimanual_limits()
    return joint_entropy(grasp_joints(getattr(grasps, "pose", grasps), spec.pose_dim), lo, hi, bins)


def _bimanual_limits():
    """``(HandSpec, lower (44,), upper (44,))``: the Shadow Hand's joint limits, once per hand."""
    from .assets import load_hand_spec

    spec = load_hand_spec()
    return spec, np.concatenate([spec.joint_lower, spec.joint_lower]), np.concatenate([spec.joint_upper, spec.joint_upper])


def run_diversity(data_dir, successful: bool = False, out_dir="experiments", bins: int = DIVERSITY.bins) -> str:
    """``experiment diversity``: H_mean / H_std (:func:`joint_entropy`) of a dataset's grasps --
    every grasp, or with ``successful`` the validated successful ones -- over all objects and per
    object. Writes ``diversity.csv`` (one row per joint: hand, joint, H_j over the whole set;
    then one summary row per object and one for the set) and ``diversity.png`` (H_j of the 44
    joints against the ln(bins) bound and the paper's H_mean), returns the markdown table."""
    import csv
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .dataset import iter_shards

    spec, lo, hi = _bimanual_limits()
    per_obj = []
    for sh in iter_shards(data_dir):
        pose = sh.grasps.pose
        if successful:
            ok = sh.validation.get("success")
            if ok is None:
                raise BimanwarpError(f"{sh.name}: --successful needs validated shards (dataset --validate)")
            pose = pose[np.asarray(ok).astype(bool)]
        per_obj.append((sh.name, grasp_joints(pose, spec.pose_dim)))
    n = sum(len(q) for _, q in per_obj)
    if n == 0:
        raise BimanwarpError(f"{data_dir}: no {'successful ' if successful else ''}grasps")
    h = joint_entropies(*_checked_joints(np.concatenate([q for _, q in per_obj]), lo, hi, bins))
    names = [f"{hand}/{j}" for hand in ("right", "left") for j in spec.joint_names]
    rows = []
    for name, q in per_obj:
        if len(q):
            hq = joint_entropies(q, lo, hi, bins)
            rows.append({"set": name, "grasps": len(q), "H_mean": float(hq.mean()), "H_std": float(hq.std())})
    rows.append({"set": f"all ({len(per_obj)} objects)", "grasps": n, "H_mean": float(h.mean()), "H_std": float(h.std())})
    rows.append({"set": "paper (BimanGrasp)", "grasps": "", "H_mean": DIVERSITY.paper[0], "H_std": DIVERSITY.paper[1]})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "diversity.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["kind", "name", "grasps", "H", "H_std", "bins", "successful_only"])
        for name, hj in zip(names, h):
            w.writerow(["joint", name, n, f"{hj:.6f}", "", bins, int(successful)])
        for r in rows[:-1]:
            w.writerow(["set", r["set"], r["grasps"], f"{r['H_mean']:.6f}", f"{r['H_std']:.6f}", bins, int(successful)])
    fig, ax = plt.subplots(figsize=(10, 4))
    J = len(spec.joint_names)
    ax.bar(np.arange(J), h[:J], color="C0", label="right hand")
    ax.bar(np.arange(J, 2 * J), h[J:], color="C1", label="left hand")
    ax.axhline(np.log(bins), color="k", ls=":", lw=1, label=f"ln {bins} (uniform)")
    ax.axhline(h.mean(), color="C2", lw=1, label=f"H_mean {h.mean():.2f} (bimanwarp)")
    ax.axhline(DIVERSITY.paper[0], color="C3", ls="--", lw=1, label=f"H_mean {DIVERSITY.paper[0]:.2f} (paper)")
    ax.set_xticks(np.arange(2 * J))
    ax.set_xticklabels([nm.split("/")[1] for nm in names], rotation=90, fontsize=6)
    ax.set_ylabel("entropy (nats)")
    ax.set_title(f"per-joint entropy, {n} {'successful ' if successful else ''}grasps, {bins} bins over each joint's range")
    ax.set_ylim(0, np.log(bins) * 1.3)  # room above the bars for the legend
    ax.legend(fontsize=7, loc="upper center", ncol=5)
    fig.tight_layout()
    fig.savefig(out / "diversity.png", dpi=120)
    plt.close(fig)
    return markdown_table(rows, ("set", "grasps", "H_mean", "H_std"), ("set", "grasps", "H_mean (nats)", "H_std (nats)"))


# ----------------------------------------------------------------------------- validation sweeps
#: The paper's success rates (%), ../shared/REFERENCE.md "Results to compare with".
PAPER_DENSITY = {5000.0: 41.02, 2500.0: 54.03, 500.0: 71.42}
PAPER_FRICTION = {0.5: 45.40, 1.0: 47.04, 1.5: 49.32, 2.0: 51.14, 2.5: 52.44, 3.0: 54.03}
PAPER_BASELINES = {  # method -> {density: %}
    "bimanual": PAPER_DENSITY,
    "uni2bim": {5000.0: 32.87, 2500.0: 45.26, 500.0: 56.69},
    "left": {5000.0: 23.38, 2500.0: 41.48, 500.0: 68.42},
    "right": {5000.0: 21.85, 2500.0: 41.95, 500.0: 68.48},
}
DENSITIES = (500.0, 2500.0, 5000.0)
FRICTIONS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
DIAMETERS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)  #: centres of the 7 bins over 0.1-0.7 m
EXPERIMENT_DIAMETER = 0.2  #: m, the paper's tables
CSV_COLUMNS = ("experiment", "method", "diameter", "density", "friction", "objects", "grasps", "success",
               "success_rate_pct", "paper_pct", "penetration", "no_contact", "slipped", "dropped")


def _load(objects, diameter):
    if isinstance(objects, (list, tuple)):  # loaded already: the rows name the requested diameter, so it must be theirs
        off = [f"{o.name} ({o.diameter:.3g} m)" for o in objects if diameter is not None and abs(o.diameter - diameter) > 1e-3 * diameter]
        if off:
            raise BimanwarpError(f"objects of another diameter than the sweep's {diameter:g} m: {', '.join(off)} (rescale them, or pass diameter=)")
        return list(objects)
    from .library import load_objects

    return load_objects(objects, diameter=diameter)


_REPORT = None  #: callable(str) receiving progress lines (the CLI prints them); None: silent


def set_reporter(fn) -> None:
    """Send the experiments' progress lines ("<object>: synthesizing left-only ...", "... done in 41 s") to ``fn``."""
    global _REPORT
    _REPORT = fn


class _stage:
    """``with _stage("msg"):`` reports msg, then how long it took."""

    def __init__(self, msg: str):
        self.msg = msg

    def __enter__(self):
        import time

        self.t0 = time.perf_counter()
        if _REPORT is not None:
            _REPORT(f"{self.msg} ...")

    def __exit__(self, *exc):
        import time

        if _REPORT is not None and exc[0] is None:
            _REPORT(f"{self.msg}: done in {time.perf_counter() - self.t0:.1f} s")


# ----------------------------------------------------------------------------- resume (module doc)
WORK = "work"  #: ``<out>/work/``: the finished stages of a sweep


def _work_dir(out_dir):
    from pathlib import Path

    return Path(out_dir) / WORK


def _work_file(work, obj, stage: str, *arrays, **key):
    """``<work>/<object name>-<stage>-<16 hex>.npz``: the hex is the SHA-256 of the object's content,
    ``arrays`` and ``key`` (:func:`bimanwarp.library.hash_arrays`). None without a work folder."""
    if work is None:
        return None
    from pathlib import Path

    from . import __version__
    from .library import hash_arrays, object_hash, safe_name

    h = hash_arrays(*arrays, extra={**key, "object": object_hash(obj), "stage": stage, "bimanwarp": __version__})
    return Path(work) / f"{safe_name(obj.name)}-{stage}-{h[:16]}.npz"


def _resumed(path, load, resume: bool):
    """What ``load(path)`` reads, or None: no file, ``resume`` off, or unreadable (then redone)."""
    from .errors import NPZ_READ_ERRORS

    if path is None or not resume or not path.is_file():
        return None
    try:
        out = load(path)
    except (BimanwarpError, KeyError, *NPZ_READ_ERRORS) as e:
        if _REPORT is not None:
            _REPORT(f"{path.name}: unreadable ({e}); redoing it")
        return None
    if _REPORT is not None:
        _REPORT(f"resumed {path.name}")
    return out


def _keep(path, arrays: dict) -> None:
    """``arrays`` as an ``.npz`` at ``path``, atomically (a reader never sees a half-written file)."""
    if path is not None:
        from .library import atomic_write_bytes, npz_bytes

        atomic_write_bytes(path, npz_bytes(arrays))


def synthesize_modes(obj, grasps: int, steps: int | None, seed: int, device, hands, modes, cfg=None, work=None,
                     resume: bool = True) -> dict:
    """``{mode: GraspSet}`` for ``modes`` among both / right / left / uni2bim of one object, all with
    the object's seed; uni2bim pairs the right-only and left-only runs chain by chain (the same
    initialization draw). With oversampling (K chains per grasp) the two single-hand runs keep all
    their chains for it and the pairs are cut jointly (:func:`bimanwarp.optimize.uni2bim` ``n``);
    the right / left baselines are those runs cut alone (:func:`bimanwarp.optimize.keep_best`:
    what ``synthesize`` returns). ``work``: folder of finished sets (module doc, "Resume")."""
    from dataclasses import asdict, replace

    from .dataset import object_seed
    from .grasps import GraspSet
    from .optimize import candidate_count, keep_best, synthesize, uni2bim

    cfg = cfg or DEFAULT
    s = object_seed(seed, obj.name)
    n_steps = cfg.mala.steps if steps is None else steps
    n_all = candidate_count(grasps, cfg.mala.oversample)
    # uni2bim needs every chain of both single-hand runs; the cut made afterwards is synthesize's own
    # only when synthesize cuts at the end (select_step None or past the last step)
    uncut = "uni2bim" in modes and n_all > grasps
    derive = uncut and (cfg.mala.select_step is None or cfg.mala.select_step >= n_steps)
    # run: a mode asked for (unless cut from its all-chain run), or a hand Uni2Bim pairs as synthesize returns it
    runs = {m: (grasps, cfg) for m in ("both", "right", "left")
            if (m in modes and not (derive and m != "both")) or (m != "both" and "uni2bim" in modes and not uncut)}
    if uncut:
        runs.update({f"{m}-all": (n_all, replace(cfg, mala=replace(cfg.mala, oversample=1.0))) for m in ("right", "left")})
    sets = {}
    for m, (n, c) in runs.items():
        path = _work_file(work, obj, f"synth-{m}", grasps=int(n), steps=n_steps, seed=s, device=str(device), cfg=asdict(c))
        sets[m] = _resumed(path, GraspSet.load_npz, resume)
        if sets[m] is None:
            mode = m.removesuffix("-all")
            with _stage(f"{obj.name}: synthesizing {BASELINE_METHODS[mode]} ({n} grasps x {n_steps} steps)"):
                sets[m] = synthesize(obj, n, steps, seed=s, device=device, hands=hands, cfg=c, hand_mode=mode)
            _keep(path, sets[m].arrays())
    if derive:
        for m in ("right", "left"):
            if m in modes:
                sets[m] = keep_best(obj, sets[m + "-all"], grasps, cfg, hands)
    if "uni2bim" in modes:
        r, l = (sets["right-all"], sets["left-all"]) if uncut else (sets["right"], sets["left"])
        sets["uni2bim"] = uni2bim(obj, r, l, hands=hands, cfg=cfg, n=grasps)
    return {m: sets[m] for m in modes}


def _vcfg(base, density=None, friction=None):
    from dataclasses import replace

    lift = base.lift
    lift = replace(lift, **{k: float(v) for k, v in (("density", density), ("friction", friction)) if v is not None})
    return replace(base, lift=lift)


class _Outcome:
    """What a sweep keeps of a validation: per grasp ``success`` and the failure ``reason``."""

    def __init__(self, success, reason):
        self.success, self.reason = np.asarray(success, bool), np.asarray(reason).astype(str)

    def __len__(self) -> int:
        return len(self.success)

    @classmethod
    def load(cls, path) -> "_Outcome":
        with np.load(path, allow_pickle=False) as z:
            out = cls(z["success"], z["reason"])
        if out.reason.shape != out.success.shape:
            raise ValueError("success and reason differ in length")
        return out


def _tally(results, expected: int | None = None) -> dict:
    """Counts over validated outcomes. ``expected``: the grasps asked for; those that never came
    (synthesis or sampling dropped them as non-finite, Uni2Bim found no pair) count as failures,
    ``dropped``, so that every row's rate is over what was asked."""
    n = sum(len(r) for r in results)
    ok = sum(int(r.success.sum()) for r in results)
    counts = {k: sum(int(np.sum(r.reason == k)) for r in results) for k in ("penetration", "no contact", "slipped")}
    total = max(n, int(expected)) if expected is not None else n
    return {"grasps": total, "success": ok, "success_rate_pct": 100.0 * ok / total if total else float("nan"),
            "penetration": counts["penetration"], "no_contact": counts["no contact"], "slipped": counts["slipped"], "dropped": total - n}


def _write(out_dir, name: str, rows: list[dict], x: str, title: str, series: str = "method", extra_columns: tuple[str, ...] = ()):
    """``<name>.csv`` (CSV_COLUMNS) and ``<name>.png`` (measured vs paper over ``x``) in ``out_dir``."""
    import csv
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{name}.csv", "w", newline="") as f:
        cols = tuple(CSV_COLUMNS) + tuple(extra_columns)
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in cols})
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, m in enumerate(dict.fromkeys(r[series] for r in rows)):
        rs = [r for r in rows if r[series] == m]
        xs = [r[x] for r in rs]
        ax.plot(xs, [r["success_rate_pct"] for r in rs], "o-", color=f"C{i}", label=f"{m} (bimanwarp)")
        paper = [(r[x], r["paper_pct"]) for r in rs if r.get("paper_pct") not in (None, "")]
        if paper:
            ax.plot(*zip(*paper), "s--", color=f"C{i}", alpha=0.6, label=f"{m} (paper)")
    ax.set_xlabel(x)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=120)
    plt.close(fig)
    return out / f"{name}.csv", out / f"{name}.png"


def _fmt(v) -> str:
    if v is None or v == "":
        return "–"
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def markdown_table(rows: list[dict], columns: tuple[str, ...], headers: tuple[str, ...]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |")
    return "\n".join(lines)


def _validate_sets(sets_per_obj, objs, hands, device, vbase, density=None, friction=None, work=None, resume: bool = True) -> list:
    """One :class:`_Outcome` per object (``work``: folder of finished ones, module doc)."""
    from .config import hashed_config
    from .validate import validate

    cfg = _vcfg(vbase, density, friction)
    out = []
    for o, g in zip(objs, sets_per_obj):
        path = _work_file(work, o, "valid", np.asarray(g.pose, np.float32), device=str(device), cfg=hashed_config(cfg))
        r = _resumed(path, _Outcome.load, resume)
        if r is None:
            with _stage(f"{o.name}: validating {len(g)} grasps (density {cfg.lift.density:g}, friction {cfg.lift.friction:g})"):
                # only the verdicts are kept: a grasp failing the penetration check needs no lift test (same verdict)
                v = validate(o, g, hands=hands, cfg=cfg, device=device, skip_penetrating=True)
            r = _Outcome(v.success, v.reason)
            _keep(path, {"success": r.success, "reason": r.reason})
        out.append(r)
    return out


def _setup(objects, diameter, device, hands):
    from .device import resolve_device
    from .hand import HandPair

    device = resolve_device(device)
    hands = hands or HandPair(device=device)
    return _load(objects, diameter), device, hands


def _base_row(experiment, method, diameter, density, friction, objs, tally, paper):
    return {"experiment": experiment, "method": method, "diameter": diameter, "density": density, "friction": friction,
            "objects": len(objs), **tally, "paper_pct": paper}


def _protocol_sweep(name: str, values, paper: dict, label: str, objects, grasps_per_object, steps, device, out_dir, seed, diameter,
                    vcfg, hands, resume: bool = True) -> str:
    """Synthesize once, validate the SAME grasps with the protocol's ``name`` (density or friction)
    set to each value; writes ``<name>.csv``/``.png`` and returns the markdown table."""
    from .config import DEFAULT_VALIDATION

    vbase = vcfg or DEFAULT_VALIDATION
    objs, device, hands = _setup(objects, diameter, device, hands)
    work = _work_dir(out_dir)
    sets = [synthesize_modes(o, grasps_per_object, steps, seed, device, hands, ("both",), work=work, resume=resume)["both"] for o in objs]
    rows = []
    for v in values:
        t = _tally(_validate_sets(sets, objs, hands, device, vbase, **{name: v}, work=work, resume=resume), grasps_per_object * len(objs))
        density = float(v) if name == "density" else vbase.lift.density
        friction = float(v) if name == "friction" else vbase.lift.friction
        rows.append(_base_row(name, "bimanual", diameter, density, friction, objs, t, paper.get(float(v))))
    _write(out_dir, name, rows, name, f"success vs {name} (d = {diameter} m)")
    return markdown_table(rows, (name, "grasps", "success", "success_rate_pct", "paper_pct"),
                          (label, "grasps", "success", "bimanwarp (%)", "paper (%)"))


def run_density_sweep(objects="library:4", grasps_per_object: int = 8, steps: int | None = None, device=None, out_dir="experiments",
                      densities=DENSITIES, seed: int = 0, diameter: float = EXPERIMENT_DIAMETER, vcfg=None, hands=None,
                      resume: bool = True) -> str:
    """Bimanual success rate at each density for the SAME synthesized grasps; writes density.csv/.png."""
    return _protocol_sweep("density", densities, PAPER_DENSITY, "ρ (kg/m³)", objects, grasps_per_object, steps, device, out_dir,
                           seed, diameter, vcfg, hands, resume)


def run_friction_sweep(objects="library:4", grasps_per_object: int = 8, steps: int | None = None, device=None, out_dir="experiments",
                       frictions=FRICTIONS, seed: int = 0, diameter: float = EXPERIMENT_DIAMETER, vcfg=None, hands=None,
                       resume: bool = True) -> str:
    """Bimanual success rate at each friction coefficient for the SAME grasps; writes friction.csv/.png."""
    return _protocol_sweep("friction", frictions, PAPER_FRICTION, "μ", objects, grasps_per_object, steps, device, out_dir,
                           seed, diameter, vcfg, hands, resume)


BASELINE_METHODS = {"both": "bimanual", "uni2bim": "uni2bim", "left": "left", "right": "right"}


def run_baselines(objects="library:4", grasps_per_object: int = 8, steps: int | None = None, device=None, out_dir="experiments",
                  densities=(2500.0,), seed: int = 0, diameter: float = EXPERIMENT_DIAMETER, vcfg=None, hands=None,
                  resume: bool = True) -> str:
    """Bimanual vs Uni2Bim vs left-only vs right-only, same protocol; writes baselines.csv/.png."""
    from .config import DEFAULT_VALIDATION

    vbase = vcfg or DEFAULT_VALIDATION
    objs, device, hands = _setup(objects, diameter, device, hands)
    work = _work_dir(out_dir)
    per_obj = [synthesize_modes(o, grasps_per_object, steps, seed, device, hands, tuple(BASELINE_METHODS), work=work, resume=resume)
               for o in objs]
    rows = []
    for mode, method in BASELINE_METHODS.items():
        for rho in densities:
            t = _tally(_validate_sets([p[mode] for p in per_obj], objs, hands, device, vbase, density=rho, work=work, resume=resume),
                       grasps_per_object * len(objs))
            rows.append(_base_row("baselines", method, diameter, float(rho), vbase.lift.friction, objs, t,
                                  PAPER_BASELINES[method].get(float(rho))))
    _write(out_dir, "baselines", rows, "density", f"baselines (d = {diameter} m)")
    return markdown_table(rows, ("method", "density", "grasps", "success", "success_rate_pct", "paper_pct"),
                          ("method", "ρ (kg/m³)", "grasps", "success", "bimanwarp (%)", "paper (%)"))


def run_diameter_sweep(objects="library:4", grasps_per_object: int = 8, steps: int | None = None, device=None, out_dir="experiments",
                       diameters=DIAMETERS, seed: int = 0, vcfg=None, hands=None, modes=("both", "left", "right"),
                       resume: bool = True) -> str:
    """Success rate per object diameter (objects rescaled to each), bimanual vs left-only vs right-only;
    writes diameter.csv/.png. The paper gives this as a figure only: no paper numbers in the table."""
    from .config import DEFAULT_VALIDATION
    from .device import resolve_device
    from .hand import HandPair

    vbase = vcfg or DEFAULT_VALIDATION
    device = resolve_device(device)
    hands = hands or HandPair(device=device)
    work = _work_dir(out_dir)
    rows = []
    results = {(m, d): [] for m in modes for d in diameters}
    for d in diameters:
        if isinstance(objects, (list, tuple)):
            raise BimanwarpError("run_diameter_sweep needs an object source (e.g. \"library:10\"), not loaded objects: it rescales them")
        objs = _load(objects, float(d))
        for o in objs:
            sets = synthesize_modes(o, grasps_per_object, steps, seed, device, hands, modes, work=work, resume=resume)
            for m in modes:
                results[(m, d)] += _validate_sets([sets[m]], [o], hands, device, vbase, work=work, resume=resume)
        for m in modes:
            rows.append(_base_row("diameter", BASELINE_METHODS[m], float(d), vbase.lift.density, vbase.lift.friction, objs,
                                  _tally(results[(m, d)], grasps_per_object * len(objs)), None))
    _write(out_dir, "diameter", rows, "diameter", "success vs object diameter")
    return markdown_table(rows, ("diameter", "method", "grasps", "success", "success_rate_pct", "paper_pct"),
                          ("diameter (m)", "method", "grasps", "success", "bimanwarp (%)", "paper (%)"))


__all__ = [
    "BASELINE_METHODS", "CSV_COLUMNS", "DENSITIES", "DIAMETERS", "FRICTIONS", "PAPER_BASELINES", "PAPER_DENSITY", "PAPER_FRICTION",
    "diversity", "grasp_joints", "joint_entropy", "markdown_table", "run_baselines", "run_density_sweep", "run_diameter_sweep",
    "run_friction_sweep", "set_reporter", "synthesize_modes",
]


# ----------------------------------------------------------------------------- DDPM evaluation
PAPER_DDPM = {5000.0: 42.39, 2500.0: 54.06, 500.0: 69.87}  #: DDPM on 225 unseen objects
PAPER_DDPM_DIVERSITY = (3.72, 0.49)
PAPER_CVAE = {2500.0: 11.85}  #: the paper's CVAE baseline on the same unseen objects


#: the LiftProtocol / StrictProtocol fields that decide a verdict's meaning (a dataset's MALA
#: outcomes are a reference for the DDPM's only when validated with the same ones)
PROTOCOL_KEYS = ("density", "friction", "gravity", "threshold", "rotation_threshold", "force_per_kg", "duration", "kp", "kd",
                 "substeps", "control_hz",
                 "contacts", "collide_every", "contact_gap", "hull_vertices", "multiccd", "contact_timeconst",
                 "noslip_iterations", "damping")


def _protocol_key(lift: dict | None):
    """The verdict-deciding fields of a lift protocol record (None: unknown; a field the record
    predates counts at its :data:`~bimanwarp.config.HASH_NEUTRAL` value)."""
    from .config import HASH_NEUTRAL

    if not isinstance(lift, dict):
        return None
    lift = {**HASH_NEUTRAL["LiftProtocol"], **lift}
    if lift.get("collide_every") == 0:  # one collision pass per control step: K = substeps
        lift["collide_every"] = lift.get("substeps")
    return tuple((k, float(lift[k]) if isinstance(lift.get(k), (int, float)) else lift.get(k)) for k in PROTOCOL_KEYS)


def run_ddpm_eval(ckpt, data_dir, grasps_per_object: int = 64, device=None, out_dir="experiments", sampler: str = "ddpm",
                  ddim_steps: int = 50, densities=(2500.0,), seed: int = 0, vcfg=None, hands=None, objects: list[str] | None = None,
                  oversample: float = 1.0, select_by: str | None = None, post="default", guide: dict | None = None,
                  max_minutes: float | None = None, resume: bool = True) -> str:
    """Success rate, diversity and sampling speed of a trained DDPM on its held-out objects.

    The test objects are the checkpoint's ``test_objects`` (its object-level split); their meshes
    come from the dataset shards in ``data_dir``. Each gets ``grasps_per_object`` samples plus the
    100-step post-process, validated at each density (``oversample`` K > 1: the best of K x as
    many by ``select_by``, default ``POSTPROCESS.select_by``, :func:`bimanwarp.ddpm.sample.sample_grasps`). ``post``: the post-process's
    MalaConfig ("default": :data:`~bimanwarp.ddpm.sample.POSTPROCESS`; None: none); ``guide``: energy guidance of the
    reverse chain (:class:`~bimanwarp.ddpm.sample.EnergyGuide` keywords). Writes ``ddpm.csv``/``ddpm.png``.

    Objects go one at a time (sample, post-process, validate). ``max_minutes``: start no further
    object once the next one would likely end past this budget (the mean time per object so far);
    the table then covers the objects done, in order, and says how many were left out.
    Resume as the sweeps (module doc): each object's sampled set and its validations are kept
    under ``<out>/work/``, keyed by the checkpoint file's SHA-256 and every sampling setting, so a
    rerun after an interruption samples only the objects not done (their grasps/s is the one
    measured when they were sampled). A CVAE checkpoint (``train-ddpm --model cvae``, the paper's baseline) is evaluated alike,
    against the paper's 11.85 %.
    """
    import hashlib
    import time
    from dataclasses import asdict

    from .config import DEFAULT_VALIDATION
    from .dataset import iter_shards, object_seed, read_manifest
    from .grasps import GraspSet
    from .ddpm.sample import POSTPROCESS, sample_grasps
    from .ddpm.train import checkpoint_file, load_checkpoint
    from .errors import BimanwarpError

    if isinstance(post, str):
        post = POSTPROCESS
    select_by = select_by or POSTPROCESS.select_by
    vbase = vcfg or DEFAULT_VALIDATION
    model, ck = load_checkpoint(ckpt, "cpu")
    kind = model.kind
    paper = PAPER_CVAE if kind == "cvae" else PAPER_DDPM
    names = list(objects) if objects is not None else list(ck["test_objects"])
    if not names:
        raise BimanwarpError(f"{ckpt}: the checkpoint holds no held-out objects (train with a test split, or pass objects)")
    trained_on = set(ck["train_objects"])
    train_families = {n.split("_")[0] for n in trained_on}
    _, device, hands = _setup([], None, device, hands)
    objs, sets, speed, mala, diams = [], [], [], [], []
    outcomes = {rho: [] for rho in densities}
    t_start, left_out = time.monotonic(), []
    configs = read_manifest(data_dir).get("configs", {})
    work = _work_dir(out_dir)
    ck_hash = hashlib.sha256(checkpoint_file(ckpt).read_bytes()).hexdigest()
    sample_key = dict(ckpt=ck_hash, n=int(grasps_per_object), sampler=sampler, ddim_steps=int(ddim_steps) if sampler == "ddim" else None,
                      seed=int(seed), oversample=float(oversample), select_by=select_by, device=str(device),
                      post=None if post is None else asdict(post), guide=guide)
    for i, sh in enumerate(iter_shards(data_dir, names)):
        if max_minutes is not None and objs:
            spent = time.monotonic() - t_start
            if spent + spent / len(objs) > 60.0 * max_minutes:
                left_out = names[i:]
                break
        g0 = sh.grasps
        diams.append(float(sh.diameter))
        if "success" in sh.validation:  # the dataset's own (MALA) grasps of this object, under the protocol they were validated with
            v = (configs.get(sh.config_hash) or {}).get("validation")
            lift = v.get("config", {}).get("lift") if isinstance(v, dict) else None
            mala.append((_protocol_key(lift), np.asarray(sh.validation["success"], bool)))
        obj = g0.object_model()
        path = _work_file(work, obj, "ddpm-sample", **sample_key)
        gs = _resumed(path, GraspSet.load_npz, resume)
        if gs is None:
            # each object its own noise (the seed of synthesis's draws for it): one shared stream would tie the objects' samples
            with _stage(f"{obj.name}: sampling {grasps_per_object} grasps ({sampler}) + post-process"):
                gs, t = sample_grasps(obj, grasps_per_object, ckpt, device=device, sampler=sampler, ddim_steps=ddim_steps,
                                      seed=object_seed(seed, obj.name), hands=hands,
                                      oversample=oversample, select_by=select_by, post=post, guide=guide)
            gs.meta["eval_grasps_per_s"] = float(t["grasps_per_s"])  # kept with the set: a resumed object keeps its measured speed
            _keep(path, gs.arrays())
        objs.append(obj)
        sets.append(gs)
        speed.append(float(gs.meta["eval_grasps_per_s"]))
        for rho in densities:
            outcomes[rho] += _validate_sets([gs], [obj], hands, device, vbase, density=rho, work=work, resume=resume)
    note = ""
    if left_out:
        note = (f"\n\ntime budget ({max_minutes:g} min) reached after {len(objs)} of {len(names)} objects; "
                f"left out: {', '.join(left_out)}")
    names = names[: len(objs)]
    # objects the model was trained on are no test of generalization: no paper figure beside them
    seen = [n for n in names if n in trained_on]
    rows = []
    h_mean, h_std = diversity(np.concatenate([s.pose for s in sets]))
    for rho in densities:
        t = _tally(outcomes[rho], grasps_per_object * len(objs))
        label = ("cvae" if kind == "cvae" else f"ddpm ({sampler})") + (f", best of {oversample:g}x by {select_by}" if oversample > 1 else "")
        label += ", no post-process" if post is None else f", post-process {post.steps} steps at T {post.temperature:g}"
        if guide is not None:
            label += f", guided (t <= {guide['t_max']}, every {guide['every']}, {guide['steps']} steps)"
        d = diams[0] if diams and np.allclose(diams, diams[0]) else float("nan")  # the objects' size in the dataset
        row = _base_row("ddpm", label, d, float(rho), vbase.lift.friction, objs, t, None if seen else paper.get(float(rho)))
        # MALA reference: the dataset's validated grasps of the same objects, where validated under this protocol
        want = _protocol_key(asdict(_vcfg(vbase, density=rho).lift))
        ref = [ok for k, ok in mala if k is not None and k == want]
        mala_pct = 100.0 * float(np.concatenate(ref).mean()) if len(ref) == len(objs) else float("nan")
        row.update(H_mean=h_mean, H_std=h_std, grasps_per_s=float(np.mean(speed)), mala_pct=mala_pct,
                   seen_families=int(sum(n.split("_")[0] in train_families for n in names)),
                   failures=f"{t['penetration']} / {t['slipped']} / {t['no_contact']}" + (f" (+{t['dropped']} non-finite)" if t["dropped"] else ""))
        rows.append(row)
    which = f"{len(objs)} training objects" if len(seen) == len(names) else (
        f"{len(objs)} objects, {len(seen)} of them training objects" if seen else f"{len(objs)} held-out objects")
    _write(out_dir, "ddpm", rows, "density", f"{kind.upper()} on {which}",
           extra_columns=("H_mean", "H_std", "grasps_per_s", "mala_pct", "seen_families"))
    table = markdown_table(rows, ("density", "objects", "grasps", "success_rate_pct", "failures", "mala_pct", "paper_pct", "H_mean", "H_std",
                                  "grasps_per_s", "seen_families"),
                           ("ρ (kg/m³)", "test objects", "grasps", "bimanwarp (%)", "failed: penetration / slipped / no contact",
                            "MALA, same objects (%)", "paper (%)", "H_mean", "H_std", "grasps/s", "families also in training"))
    foot = f"objects: {which}; paper diversity (DDPM): {PAPER_DDPM_DIVERSITY[0]} ± {PAPER_DDPM_DIVERSITY[1]}"
    if kind == "cvae":
        foot += " (the paper reports none for its CVAE; it names 18 ms per CVAE grasp)"
    if seen:
        foot += " — the paper's success rate is for unseen objects, so none is set beside training objects"
    return table + "\n\n" + foot + note
