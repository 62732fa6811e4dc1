"""The ``bimanwarp`` command."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import BimanwarpError


def _console():
    from rich.console import Console

    return Console()


def _load_objects(args, select: str | None = None):
    """The objects of --mesh or --usd (default: the demo scene); ``select``: only the one of this
    name or prim path (the stage's other objects are not repaired)."""
    from .assets import demo_scene_path
    from .objects import load_object
    from .usd import load_scene_objects

    for flag, v in (("--diameter", args.diameter), ("--density", args.density)):
        if v is not None and not (np.isfinite(v) and v > 0):  # the flag named, not the prim it would be applied to
            raise BimanwarpError(f"{flag} must be positive, got {v}")
    if args.mesh:
        return [load_object(args.mesh, diameter=args.diameter, density=args.density)]
    return load_scene_objects(args.usd or demo_scene_path(), diameter=args.diameter, density=args.density, select=select)


def cmd_info(args) -> int:
    from rich.table import Table

    import warp as wp

    from .assets import assets_dir, load_hand_spec

    con = _console()
    spec = load_hand_spec()
    wp.init()
    devices = ["cpu"] + [str(d) for d in wp.get_cuda_devices()]
    con.print(f"[bold]bimanwarp[/] assets: {assets_dir()}  devices: {', '.join(devices)}")
    t = Table(title=f"hand asset: {spec.name} (right; left = mirrored)")
    for col in ("joint", "lower", "upper", "relaxed"):
        t.add_column(col, justify="right" if col != "joint" else "left")
    for i, n in enumerate(spec.joint_names):
        t.add_row(n, f"{spec.joint_lower[i]:+.3f}", f"{spec.joint_upper[i]:+.3f}", f"{spec.relaxed_pose[i]:+.2f}")
    con.print(t)
    con.print(
        f"{spec.n_bodies} links, {len(spec.collision)} collision shapes, {len(spec.contact_candidates)} contact candidates, "
        f"{len(spec.keypoints)} keypoints, {len(spec.surface_points)} surface points per hand; pose vector {2 * spec.pose_dim} numbers"
    )
    return 0


def cmd_inspect(args) -> int:
    """Load the scene's objects and evaluate a batch of random two-hand poses around each."""
    from rich.table import Table

    from .device import resolve_device
    from .hand import HandPair

    con = _console()
    if args.batch < 1:
        raise BimanwarpError(f"--batch must be at least 1, got {args.batch}")
    _check_seed(args.seed)
    device = resolve_device(args.device)
    objs = [_pick_object(args)] if args.object else _load_objects(args)  # --object: that prim alone (the others not repaired)
    t = Table(title="objects")
    for col in ("name", "diameter m", "volume L", "mass kg", "density", "friction", "faces", "repairs"):
        t.add_column(col)
    for o in objs:
        t.add_row(o.name, f"{o.diameter:.3f}", f"{o.volume * 1e3:.3f}", f"{o.mass:.3f}", f"{o.density:g}", f"{o.friction:g}", str(len(o.faces)), "; ".join(o.repairs) or "-")
    con.print(t)

    hp = HandPair(device=device)
    for o in objs:
        pose = hp.random_pose(args.batch, seed=args.seed, spread=o.diameter)
        hp.forward(pose)  # compile / warm up
        t0 = time.perf_counter()
        st = hp.forward(pose)
        import warp as wp

        wp.synchronize_device(device)
        dt = time.perf_counter() - t0
        pts = st.surface_points.numpy().reshape(-1, 3)
        d, _, _ = o.signed_distance(pts, device=device)
        inside = (d < 0).reshape(args.batch, -1).any(1).mean()
        con.print(
            f"[bold]{o.name}[/]: FK of {args.batch} hand pairs on {device} in {dt * 1e3:.2f} ms; "
            f"{inside:.0%} of random poses put hand surface points inside the object (min SDF {d.min() * 1e3:.1f} mm)"
        )
    con.print("[dim]grasp synthesis (`bimanwarp synth`) builds on this model; see the README.[/]")
    return 0


def _pick_object(args):
    if args.object and not args.mesh:
        return _load_objects(args, select=args.object)[0]
    objs = _load_objects(args)
    if args.object and objs[0].name != args.object:
        raise BimanwarpError(f"{args.mesh}: no object named {args.object!r} (have: {objs[0].name}; a mesh file holds one object, "
                             "--object picks one prim of a --usd stage)")
    if len(objs) > 1:
        _console().print(f"[yellow]{len(objs)} objects in the stage; using {objs[0].name!r} (choose with --object)[/]")
    return objs[0]


#: --oversample's upper bound: K x n chains are simulated at once
MAX_OVERSAMPLE = 64


def _check_seed(seed: int) -> None:
    if not 0 <= int(seed) < 2**63:
        raise BimanwarpError(f"--seed must be in [0, 2**63), got {seed}")


def _check_run(batch: int | None, steps: int | None, seed: int) -> None:
    """synth / dataset: --batch, --steps (None: the default) and --seed, before any work."""
    if batch is not None and batch < 1:
        raise BimanwarpError(f"--batch must be at least 1, got {batch}")
    if steps is not None and steps < 0:
        raise BimanwarpError(f"--steps must be >= 0, got {steps}")
    _check_seed(seed)


def _check_outputs(paths, inputs=()) -> None:
    """Before any work: each output path is not a folder, not one of the ``inputs``, and its folder
    can be made and written (one clear error instead of a traceback after the synthesis)."""
    import os

    ins = {Path(p).resolve() for p in inputs if p}
    for p in map(Path, paths):
        if p.is_dir():
            raise BimanwarpError(f"{p}: is a folder; give a file name")
        if p.resolve() in ins:
            raise BimanwarpError(f"{p}: is an input of this command; write the output elsewhere")
        parent = p.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise BimanwarpError(f"{p}: cannot write there ({parent} is not a writable folder)")


_SWEEP_FLAGS = {"out", "seed", "device", "objects", "grasps_per_object", "steps", "no_resume"}
#: the flags each `experiment NAME` reads (the others are refused when given, not ignored)
EXPERIMENT_FLAGS = {
    "diversity": {"data", "successful", "out"},
    **{n: _SWEEP_FLAGS for n in ("density", "friction", "baselines", "diameter")},
    "ddpm": {"out", "seed", "device", "data", "grasps_per_object", "no_resume", "ckpt", "oversample", "select_by", "train_objects",
             "max_minutes", "post_steps", "post_temperature", "guide"},
}


#: the flags each `dataset ACTION` reads (the building run's flags are refused there, not ignored)
DATASET_ACTION_FLAGS = {"export": {"out", "usd", "names", "max_grasps", "layout"}, "pack": set(), "verify": set(), "merge": {"out"}}


def _refuse_unused(args, argv: list[str], uses: set, what: str, others: dict | None = None) -> None:
    """One error naming the flags given to ``what`` that it does not use (a flag counts as given
    when its value differs from the parser's default), instead of ignoring them; ``others``
    (name -> label, keys of EXPERIMENT_FLAGS) says which commands do use them."""
    defaults = vars(build_parser().parse_args(argv))
    unused = [k for k, v in vars(args).items() if k not in uses and k in defaults and k not in ("func", "name", "action", "paths")
              and v != defaults[k]]
    if unused:
        flags = ", ".join(f"--{k.replace('_', '-')}" for k in unused)
        users = [label for n, label in (others or {}).items() if all(k in EXPERIMENT_FLAGS[n] for k in unused)]
        raise BimanwarpError(f"{what} does not use {flags}" + (f" (they apply to {' / '.join(users)})" if users else ""))


def _check_folder(path, flag: str) -> None:
    """An output folder (made if missing) that is a file already: one clear error before any work."""
    if path is not None and Path(path).exists() and not Path(path).is_dir():
        raise BimanwarpError(f"{flag} {path}: is a file; give a folder")


def _default_batch(device: str) -> int:
    return 1024 if device.startswith("cuda") else 8


def cmd_synth(args) -> int:
    """Synthesize bimanual grasps of one object by MALA over the grasp energy."""

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
    from rich.table import Table

    from .config import DEFAULT
    from .device import resolve_device
    from .grasps import ENERGY_TERMS
    from .hand import HandPair
    from .optimize import candidate_count, clean_mask, synthesize
    from .usd import STAGE_SUFFIXES, write_grasps

    con = _console()
    device = resolve_device(args.device)
    batch = _default_batch(device) if args.batch is None else args.batch
    steps = DEFAULT.mala.steps if args.steps is None else args.steps
    _check_run(batch, steps, args.seed)
    if args.report_every < 1:
        raise BimanwarpError(f"--report-every must be at least 1, got {args.report_every}")
    cfg = _synthesis_config(args)
    out = Path(args.out)
    if out.suffix not in STAGE_SUFFIXES:
        raise BimanwarpError(f"--out must end in .usda, .usdc or .usd, got {out}")
    png = None if args.plot is None else (Path(args.plot) if args.plot else out.with_suffix(".png"))
    _check_outputs([out, out.with_suffix(".npz")] + ([png] if png else []), inputs=[args.usd, args.mesh])
    obj = _pick_object(args)
    if args.validate:  # the validation flags are checked now, not after minutes of synthesis
        _validation_config(args, obj)
    hands = HandPair(device=device)
    chains = f" (best of {candidate_count(batch, cfg.mala.oversample)} chains by {cfg.mala.select_by})" if cfg.mala.oversample > 1 else ""
    con.print(f"[bold]{obj.name}[/]: diameter {obj.diameter:.3f} m, mass {obj.mass:.3f} kg; {batch} grasps{chains} x {steps} steps on {device}")
    history: list = []
    t0 = time.perf_counter()
    with Progress(TextColumn("[bold]synth"), BarColumn(), TextColumn("{task.completed}/{task.total} steps"),
                  TextColumn("E {task.fields[energy]:.3f}  accept {task.fields[accept]:.0%}  T {task.fields[temp]:.3g}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=con, transient=False) as bar:
        task = bar.add_task("synth", total=steps, energy=float("nan"), accept=0.0, temp=DEFAULT.mala.temperature)

        def cb(st):
            bar.update(task, completed=st.step, energy=st.mean_energy, accept=st.accept_rate, temp=st.temperature)

        grasps = synthesize(obj, batch, steps, seed=args.seed, device=device, cfg=cfg, hands=hands, callback=cb, every=args.report_every,
                            history=history)
    dt = time.perf_counter() - t0

    if len(grasps) == 0:
        raise BimanwarpError(f"every grasp was non-finite ({grasps.meta.get('dropped_nonfinite', '?')} dropped); nothing to write "
                             "(an energy weight too large for float32?)")
    c = grasps.meta.get("selection", {}).get("candidates")
    kept = f", the kept of {c} chains (the bar's E: all {c})" if c else ""
    t = Table(title=f"{len(grasps)} grasps of {obj.name} after {steps} steps ({dt:.1f} s, {len(grasps) / dt:.2f} grasps/s){kept}")
    t.add_column("term")
    for col in ("mean", "median", "min", "max"):
        t.add_column(col, justify="right")
    for name in ENERGY_TERMS + ("total",):
        v = grasps.energy if name == "total" else grasps.terms[name]
        t.add_row(name, *(f"{f(v):.4g}" for f in (np.mean, np.median, np.min, np.max)))
    con.print(t)
    th = DEFAULT.thresholds
    ok = clean_mask(grasps.terms, th)
    con.print(
        f"fc < {th.fc}: {np.mean(grasps.terms['fc'] < th.fc):.1%}   dis < {th.dis} m: {np.mean(grasps.terms['dis'] < th.dis):.1%}   "
        f"pen < {th.pen} m: {np.mean(grasps.terms['objpen'] < th.pen):.1%}   [bold]all three: {ok.mean():.1%}[/]"
    )
    if "selection" in grasps.meta:
        sel = grasps.meta["selection"]
        by = sel.get("by")
        crit = {"fc": "the {kept} of lowest E_fc", "energy": "the {kept} of lowest energy"}.get(
            by, "the {kept} passing the validator's geometric check first ({passed} of the candidates passed, {kept_passed} of the kept), then by lowest E_fc")
        crit = crit.format(kept=sel["kept"], passed=sel.get("candidates_passed", "?"), kept_passed=sel.get("kept_passed", "?"))
        con.print(f"oversampling: {sel['candidates']} candidates, {crit}, kept after step {sel['at_step']} "
                  f"(kept energy <= {sel['energy_cutoff']:.3g}; candidates up to {sel['candidate_max_energy']:.3g})")
    if grasps.meta.get("rejected_nonfinite"):
        con.print(f"[yellow]{grasps.meta['rejected_nonfinite']} non-finite proposals were rejected; "
                  f"{grasps.meta['dropped_nonfinite']} grasps never became finite and were dropped[/]")
    npz = grasps.save_npz(out.with_suffix(".npz"))  # the numbers first: they survive a failing USD write
    write_grasps(out, grasps, hands=hands, layout=args.layout)
    con.print(f"wrote {out} ({args.layout} layout) and {npz}")
    if args.validate:
        _run_validation(con, obj, grasps, args, out, npz)
    if png is not None:
        _plot_history(history, png, title=f"{obj.name}: {batch} grasps on {device}", energy_cfg=cfg.energy)
        con.print(f"wrote {png}")
    return 0


def _synthesis_config(args):
    """The synthesis Config with the command's flags (those it has, and was given) applied:
    --contact-model, --preload, --hard-penetration, --oversample, --select-by, --select-step,
    --weight; bad values give one error."""
    from .config import DEFAULT

    flag = {n: getattr(args, n, None) for n in ("contact_model", "preload", "hard_penetration", "oversample", "select_by", "select_step")}
    if flag["preload"] is not None and not 0 <= flag["preload"] < 0.005:  # also NaN
        raise BimanwarpError(f"--preload must be in [0, 0.005) m, got {flag['preload']}")
    if flag["hard_penetration"] is not None and not flag["hard_penetration"] >= 0:  # also NaN
        raise BimanwarpError(f"--hard-penetration must be >= 0 m, got {flag['hard_penetration']}")
    if flag["oversample"] is not None and not 1 <= flag["oversample"] <= MAX_OVERSAMPLE:  # also NaN, inf
        raise BimanwarpError(f"--oversample must be in [1, {MAX_OVERSAMPLE}], got {flag['oversample']:g}")
    if flag["select_step"] is not None and flag["select_step"] < 0:
        raise BimanwarpError(f"--select-step must be >= 0, got {flag['select_step']}")

    def given(*names):
        return {n: flag[n] for n in names if flag[n] is not None}

    weights = replace(DEFAULT.energy.weights, **_weight_overrides(getattr(args, "weight", None) or []))
    return replace(DEFAULT, energy=replace(DEFAULT.energy, weights=weights, **given("contact_model", "preload")),
                   mala=replace(DEFAULT.mala, **given("hard_penetration", "oversample", "select_by", "select_step")))


#: --weight also takes the energy terms' names (synth's summary table, GraspSet.terms) for the weights named otherwise
WEIGHT_ALIASES = {"objpen": "pen", "selfpen": "spen", "joint": "joints"}


def _weight_overrides(items) -> dict:
    """``--weight NAME=VALUE`` (repeatable) -> {name: value} for EnergyWeights; one clear error for
    an unknown name, a malformed item or a negative / non-finite value."""
    from dataclasses import fields

    from .config import EnergyWeights, parse_overrides

    out = {}
    for item in items:
        key, eq, val = item.partition("=")
        item = f"{WEIGHT_ALIASES.get(key.strip(), key)}{eq}{val}"  # the summary table's term names work too
        try:
            one = parse_overrides(item, EnergyWeights)[0]
        except ValueError:
            one = {}
        if not one or not all(0 <= v <= float(np.finfo(np.float32).max) for v in one.values()):  # also NaN; the energy is float32
            names = ", ".join(f.name for f in fields(EnergyWeights))
            raise BimanwarpError(f"--weight takes NAME=VALUE with NAME one of {names} (or the terms' names "
                                 f"{', '.join(WEIGHT_ALIASES)}) and VALUE >= 0, got {item!r}")
        out.update(one)
    return out


def _sample_selection(args) -> dict:
    """``sample`` / ``experiment ddpm``: --oversample (default 1: every sample kept) and --select-by
    (default the post-process's, ``POSTPROCESS.select_by``)."""
    from .ddpm.sample import POSTPROCESS

    return {"oversample": 1.0 if args.oversample is None else args.oversample, "select_by": args.select_by or POSTPROCESS.select_by}


def _add_post_args(p) -> None:
    from .ddpm.sample import POSTPROCESS

    p.add_argument("--post-steps", type=int, default=POSTPROCESS.steps, help=f"energy post-process steps (default {POSTPROCESS.steps}; 0: none)")
    p.add_argument("--post-temperature", type=float, default=POSTPROCESS.temperature,
                   help=f"its starting MALA temperature (default {POSTPROCESS.temperature:g}; decays as in synthesis)")
    p.add_argument("--guide", metavar="T_MAX,EVERY,STEPS",
                   help="energy guidance of the reverse chain: at every EVERY-th step from T_MAX down, STEPS post-process MALA steps "
                        "on the model's clean-grasp estimate (e.g. 200,20,10; default: none)")


def _post_config(args):
    """``sample`` / ``experiment ddpm``: the post-process MalaConfig (None: no post-process)."""
    from .ddpm.sample import POSTPROCESS

    if args.post_steps < 0 or not args.post_temperature > 0:
        raise BimanwarpError(f"--post-steps must be >= 0 and --post-temperature > 0, got {args.post_steps} and {args.post_temperature}")
    return None if args.post_steps == 0 else replace(POSTPROCESS, steps=args.post_steps, temperature=args.post_temperature)


def _guide_config(args) -> dict | None:
    """``sample`` / ``experiment ddpm``: --guide T_MAX,EVERY,STEPS as EnergyGuide keywords (None: no guidance;
    EnergyGuide checks the ranges)."""
    if not getattr(args, "guide", None):
        return None
    try:
        t_max, every, steps = (int(x) for x in args.guide.split(","))
    except ValueError:
        raise BimanwarpError(f"--guide must be three integers T_MAX,EVERY,STEPS (e.g. 200,20,10), got {args.guide!r}") from None
    return {"t_max": t_max, "every": every, "steps": steps}


def cmd_train_ddpm(args) -> int:
    """Train BimanGrasp-DDPM on the successful grasps of dataset shards."""

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .ddpm.train import TrainConfig, load_training_data, parse_widths, split_objects, train

    con = _console()
    cfg = TrainConfig()
    cfg = replace(cfg, **{k: v for k, v in (("steps", args.steps), ("batch", args.batch), ("lr", args.lr), ("lr_final", args.lr_final), ("n_points", args.points),
                                          ("ckpt_every", args.ckpt_every), ("seed", args.seed), ("augment", args.augment)) if v is not None}, amp=args.amp)
    if cfg.steps < 1 or cfg.batch < 1:
        raise BimanwarpError("--steps and --batch must be at least 1")
    if cfg.n_points < 16 or cfg.ckpt_every < 1:
        raise BimanwarpError(f"--points must be at least 16 and --ckpt-every at least 1, got {cfg.n_points} and {cfg.ckpt_every}")
    if not (np.isfinite(cfg.lr) and cfg.lr > 0) or (cfg.lr_final is not None and not 0 <= cfg.lr_final <= cfg.lr):
        raise BimanwarpError(f"--lr must be positive and --lr-final in [0, --lr], got {cfg.lr:g} and {cfg.lr_final}")
    if args.widths is not None:
        cfg = replace(cfg, model=replace(cfg.model, widths=parse_widths(args.widths)))
    cfg = replace(cfg, model=replace(cfg.model, kind=args.model, **{k: v for k, v in (("latent_dim", args.latent_dim), ("kl_weight", args.kl_weight))
                                                                   if v is not None}))
    if args.model != "cvae" and (args.latent_dim is not None or args.kl_weight is not None):
        raise BimanwarpError("--latent-dim and --kl-weight are settings of --model cvae")
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise BimanwarpError(f"--max-minutes must be positive, got {args.max_minutes}")
    if args.device is not None:
        from .device import resolve_device

        resolve_device(args.device)  # one clear error for a device that does not exist (torch and Warp name them alike)
    device = args.device or ("cuda" if __import__("torch").cuda.is_available() else "cpu")
    last, prev = Path(args.out) / "last.pt", None
    if not args.no_resume and last.is_file():  # say what a resumed run continues, and what it changes
        from .ddpm.train import load_checkpoint

        _, prev = load_checkpoint(last, "cpu")
        tc = prev.get("train_config", {})
        changed = [f"{flag} {tc[k]} -> {getattr(cfg, k)}" for flag, k in (("--batch", "batch"), ("--points", "n_points"), ("--lr", "lr"),
                   ("--lr-final", "lr_final"), ("--ckpt-every", "ckpt_every"), ("--seed", "seed")) if k in tc and tc[k] != getattr(cfg, k)]
        con.print(f"resuming {last} at step {int(prev['step'])}" + (f"; [yellow]settings changed: {', '.join(changed)}[/] (the flags given "
                                                                    "now apply; give the checkpoint's to continue it exactly)" if changed else ""))
    data = load_training_data(args.data, cfg.n_points, cfg.seed)
    tr, te = split_objects([d.name for d in data], cfg.test_fraction, cfg.seed)
    n_grasps = sum(len(d.poses) for d in data if d.name in tr)
    con.print(f"{len(data)} objects with successful grasps ({data[0].source}): {len(tr)} train ({n_grasps} grasps), {len(te)} held out"
              f"{' (' + ', '.join(sorted(te)) + ')' if 0 < len(te) <= 12 else ''}; device {device}")
    with Progress(TextColumn("[bold]train"), BarColumn(), TextColumn("{task.completed}/{task.total}  loss {task.fields[loss]:.4f}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=con) as bar:
        task = bar.add_task("train", total=cfg.steps, loss=float("nan"))
        ck = train(args.data, args.out, cfg, device=device, resume=not args.no_resume,
                   progress=lambda step, loss: bar.update(task, completed=step, loss=loss) if step % 10 == 0 or step == cfg.steps else None, data=data,
                   max_seconds=None if args.max_minutes is None else 60.0 * args.max_minutes)
    if prev is not None and int(prev["step"]) >= cfg.steps:  # train() checked the checkpoint and left it as it was
        con.print(f"nothing to train: the checkpoint is at step {int(prev['step'])} of --steps {cfg.steps} (raise --steps to train on)")
        return 0
    tail = min(100, len(ck["losses"]))
    con.print(f"step {ck['step']}: loss (mean of last {tail}) {np.mean(ck['losses'][-tail:]):.4f}; wrote {args.out}/last.pt and loss.png")
    return 0


def cmd_sample(args) -> int:
    """Sample grasps for an object from a trained DDPM, then the 100-step energy post-process."""

    from .ddpm.sample import sample_grasps
    from .device import resolve_device
    from .optimize import clean_mask
    from .usd import STAGE_SUFFIXES, write_grasps

    con = _console()
    out = Path(args.out)
    if out.suffix not in STAGE_SUFFIXES:
        raise BimanwarpError(f"--out must end in .usda, .usdc or .usd, got {out}")
    _check_seed(args.seed)
    if args.ddim_steps is not None and args.sampler != "ddim":
        raise BimanwarpError(f"--ddim-steps applies to --sampler ddim only (this run samples the full {args.sampler} chain)")
    ddim_steps = 50 if args.ddim_steps is None else args.ddim_steps
    if ddim_steps < 1:
        raise BimanwarpError(f"--ddim-steps must be at least 1, got {ddim_steps}")
    _check_outputs([out, out.with_suffix(".npz")], inputs=[args.usd, args.mesh])
    device = resolve_device(args.device)
    obj = _pick_object(args)

    post = _post_config(args)
    grasps, t = sample_grasps(obj, args.n, args.ckpt, device=device, sampler=args.sampler, ddim_steps=ddim_steps, seed=args.seed, post=post,
                              guide=_guide_config(args), **_sample_selection(args))
    ok = clean_mask(grasps.terms)
    sel = grasps.meta.get("selection")
    con.print(f"{len(grasps)} grasps of {obj.name}" + (f" (best {sel['kept']} of {sel['candidates']} samples by {sel['by']})" if sel else "") +
              f": sampling ({args.sampler}) {t['sample_s']:.2f} s, post-process "
              f"({args.post_steps} steps) {t['postprocess_s']:.2f} s -> {t['grasps_per_s']:.1f} grasps/s; "
              f"{ok.mean():.1%} meet fc/dis/pen thresholds")
    if len(grasps) == 0:
        raise BimanwarpError("every sampled grasp was non-finite; nothing to write")
    npz = grasps.save_npz(out.with_suffix(".npz"))
    write_grasps(out, grasps, layout=args.layout)
    con.print(f"wrote {out} and {npz}")
    if args.validate:
        _run_validation(con, obj, grasps, args, out, npz)
    return 0


def _validation_config(args, obj=None):
    """The validation Config of the command's flags. The lift test's density: --density, else the
    object's own (``obj``: synth's object or the grasp file's, so that ``synth --validate`` and a
    later ``validate`` of its file agree; 2500 unless a --density, scene or file says otherwise).
    --random-rotations' directions are seeded by --seed (synth's seed; validate's own flag)."""
    from .config import DEFAULT_VALIDATION, NEWTON_CONTACT_GAP, STRICT_VALIDATION
    from .validate import check_contact_settings, trial_directions

    base = STRICT_VALIDATION if getattr(args, "protocol", "paper") == "strict" else DEFAULT_VALIDATION
    lift = base.lift
    density = args.density if args.density is not None or obj is None else float(obj.density)
    over = {k: v for k, v in (("density", density), ("friction", args.friction), ("close_fingers", args.close_fingers),
                              ("target_ramp", getattr(args, "target_ramp", None))) if v is not None}
    for k, v in over.items():
        if not np.isfinite(v) or v < 0 or (k == "density" and v == 0):
            raise BimanwarpError(f"--{k.replace('_', '-')} must be {'positive' if k == 'density' else '>= 0'}, got {v}")
    if getattr(args, "squeeze_rule", None):
        over["squeeze_rule"] = args.squeeze_rule
    if getattr(args, "damping", None):
        over["damping"] = args.damping
    if getattr(args, "substeps", None) is not None:  # its bounds: check_contact_settings below
        over["substeps"] = args.substeps
    if getattr(args, "screen_substeps", None) is not None:  # likewise
        over["screen_substeps"] = args.screen_substeps
    if getattr(args, "deterministic", False):
        over["deterministic"] = True
    if getattr(args, "hessian", None):
        over["hessian"] = args.hessian
    if getattr(args, "engine", None):
        over["engine"] = args.engine
    if getattr(args, "contacts", None) == "newton":  # one collision pass per control step (README "Collision pipeline")
        over.update(contacts="newton", contact_gap=NEWTON_CONTACT_GAP)
    if getattr(args, "collide_every", None) is not None:  # its bounds: check_contact_settings below
        over["collide_every"] = args.collide_every
        if args.collide_every == 1 and over.get("contacts", lift.contacts) == "mujoco":
            over["contact_gap"] = 0.0  # unused there: exactly the validator before 2026-12-24 (its datasets' config hash)
    if getattr(args, "noslip", None) is not None:
        if not 0 <= args.noslip <= 1000:
            raise BimanwarpError(f"--noslip must be in [0, 1000] sweeps, got {args.noslip}")
        over["noslip_iterations"] = args.noslip
    k = getattr(args, "random_rotations", None) or 0
    if k < 0:
        raise BimanwarpError(f"--random-rotations must be >= 0, got {k}")
    if k:
        over["directions"] = tuple(tuple(float(x) for x in d) for d in trial_directions(k, seed=getattr(args, "seed", 0) or 0))
    cfg = replace(base, lift=replace(lift, **over))
    check_contact_settings(cfg.lift)  # the lift test's own check of these settings, before a model is built
    # (--screen-substeps "auto", the default, stays "auto": validate() resolves it on its device, and a dataset's
    # config hash takes it as no screen)
    return cfg


def _run_validation(con, obj, grasps, args, usd_path, npz_path):
    """Validate, print the summary, write the results into the USD stage and the .npz."""
    import os

    from rich.table import Table

    from .usd import write_grasp_arrays
    from .validate import validate

    import warp as wp

    from .device import resolve_device

    # --screen-substeps "auto" (the default) as validate() resolves it on this device for these grasps (5 on CUDA for
    # 1,000 or more, else off): the printed settings and the valid_screen_substeps the files record
    cfg = _validation_config(args, obj).on_device(wp.get_device(resolve_device(args.device)).is_cuda, len(grasps))
    strict = hasattr(cfg.lift, "force_per_kg")
    what = (f"strict protocol: squeeze, then {cfg.lift.force_per_kg:g} N/kg external force" if strict
            else f"paper protocol: gravity {cfg.lift.gravity:g} m/s^2")
    con.print(f"validating {len(grasps)} grasps ({what}): {len(cfg.lift.directions)} trials each, density {cfg.lift.density:g} kg/m^3 "
              f"({cfg.lift.density * obj.volume:.3f} kg), friction {cfg.lift.friction:g}, {cfg.lift.steps} steps x {cfg.lift.substeps} substeps, "
              + (f"screened at {cfg.lift.screen_substeps} substeps (flagged trials re-run at {cfg.lift.substeps}), " if cfg.lift.screen_substeps else "")
              + ("[bold]stepped by MuJoCo C (its contacts every substep)[/]" if cfg.lift.engine == "mujoco_c" else
                 f"MuJoCo-Warp contacts ({cfg.lift.collision_pass})" if cfg.lift.contacts == "mujoco" else
                 f"[bold]{cfg.lift.contacts} contacts[/] ({cfg.lift.collision_pass}; not comparable with the default's figures)")
              + (f", [bold]noslip {cfg.lift.noslip_iterations}[/] (no friction creep; not comparable with the default's figures)" if cfg.lift.noslip_iterations else "")
              + (", Kd as joint damping" if cfg.lift.damping == "joint" else
                 ", [bold]Kd inside the drives[/] (clamped with P, the figures before 2026-12-23: unconverged at 8 substeps when drives saturate)"))
    res = validate(obj, grasps, cfg=cfg, device=args.device, workers=getattr(args, "workers", 1))
    s = res.summary()
    procs = f", {s['workers']} processes" if s.get("workers") else ""
    t = Table(title=f"lift test + penetration check ({s['seconds']:.1f} s on {s['device']}{procs})")
    t.add_column("result")
    t.add_column("grasps", justify="right")
    t.add_row("[bold]success[/]", f"{s['success']} ({s['success_rate']:.1%})")
    for reason, n in s["failures"].items():
        t.add_row(f"failed: {reason}", str(n))
    t.add_row("held in all trials (any penetration)", f"{s['held_rate']:.1%}")
    con.print(t)
    names = ["-x", "+x", "-y", "+y", "-z", "+z"] + [f"r{i}" for i in range(len(s["trial_success_rate"]) - 6)]
    con.print("per-trial hold rate (" + ", ".join(names) + "): " + ", ".join(f"{x:.0%}" for x in s["trial_success_rate"]))
    # which collision pipeline made these verdicts (README "Collision pipeline"; a file without it: MuJoCo-Warp's)
    # and whether the noslip solver did (0: off, every file without it); where the drives' Kd acted (a file without it: drive);
    # the physics substeps per control step (a file without it: 8) and the substeps per collision pass (a file without it: 1)
    # (and what stepped the physics: a file without it, MuJoCo-Warp; MuJoCo C detects every substep)
    arrays = {**res.as_arrays(), "valid_contacts": np.full(len(grasps), cfg.lift.contacts),
              "valid_collide_every": np.full(len(grasps), int(cfg.lift.collision_period), dtype=np.int32),
              "valid_noslip": np.full(len(grasps), int(cfg.lift.noslip_iterations), dtype=np.int32),
              "valid_damping": np.full(len(grasps), cfg.lift.damping),
              "valid_substeps": np.full(len(grasps), int(cfg.lift.substeps), dtype=np.int32),
              # the screen's substeps (0 = none, as a file without it); trials held there keep its motion
              "valid_screen_substeps": np.full(len(grasps), int(cfg.lift.screen_substeps), dtype=np.int32),
              "valid_engine": np.full(len(grasps), cfg.lift.engine)}
    if usd_path is not None:
        write_grasp_arrays(usd_path, {k.replace("valid_", "valid:", 1): v for k, v in arrays.items()})
    if npz_path is not None and npz_path.exists():
        with np.load(npz_path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        pose = data.get("pose")
        if pose is None or pose.shape != grasps.pose.shape or not np.allclose(pose, grasps.pose, atol=1e-6):
            # g.usda and g.usdc share g.npz: never append one file's verdicts to another's grasps
            con.print(f"[yellow]{npz_path} holds other grasps than {usd_path}; its results were not written there[/]")
            npz_path = None
        else:
            tmp = npz_path.with_name(npz_path.name + ".tmp.npz")
            np.savez(tmp, **{**data, **arrays})
            os.replace(tmp, npz_path)
    con.print(f"results written to {', '.join(str(p) for p in (usd_path, npz_path) if p is not None)}")
    return res


def cmd_validate(args) -> int:
    """Validate the grasps of a grasp stage (.usda/.usdc) or .npz in Newton."""

    from .grasps import GraspSet
    from .usd import STAGE_SUFFIXES, read_grasps

    con = _console()
    _check_seed(args.seed)
    path = Path(args.grasps)
    if path.suffix not in STAGE_SUFFIXES + (".npz",):
        raise BimanwarpError(f"{path}: expected a grasp stage (.usda, .usdc, .usd) or a grasp .npz, as synth / sample / dataset export "
                             "write them (an object mesh is synthesized first: bimanwarp synth --mesh FILE --validate)")
    if path.suffix == ".npz" and path.parent.name == "shards" and (path.parent.parent / "manifest.json").is_file():
        raise BimanwarpError(f"{path}: a shard of the dataset {path.parent.parent}, whose manifest records its sha256: validating it "
                             "in place would break the dataset (dataset verify); rerun the dataset command with --validate, or "
                             "validate a copy of the shard outside the dataset folder")
    if path.suffix == ".npz":
        grasps, usd_path, npz_path = GraspSet.load_npz(path), None, path
    else:
        grasps, usd_path = read_grasps(path), path
        npz_path = path.with_suffix(".npz") if path.with_suffix(".npz").exists() else None
    obj = grasps.object_model()
    if args.record:
        from .usd import write_recording
        from .validate import record_grasp

        try:
            index = int(args.record[0])
        except ValueError:
            raise BimanwarpError(f"--record N OUT.usda: N must be a grasp index, got {args.record[0]!r}") from None
        cfg = _validation_config(args, obj)
        if Path(args.record[1]).suffix not in STAGE_SUFFIXES:  # before the simulation, not after it
            raise BimanwarpError(f"--record N OUT: OUT must end in .usda, .usdc or .usd, got {args.record[1]!r}")
        _check_outputs([args.record[1]], inputs=[path, npz_path])
        traj, labels = record_grasp(obj, grasps, index, cfg, device=args.device)
        out = write_recording(args.record[1], grasps, index, traj, labels, directions=cfg.lift.directions)
        con.print(f"wrote {out}: grasp {index}, {len(cfg.lift.directions)} trials side by side, {traj.shape[0]} time samples (codes 0 to {traj.shape[0] - 1}) at 60 per second")
        return 0
    _run_validation(con, obj, grasps, args, usd_path, npz_path)
    return 0


def cmd_dataset(args) -> int:
    """Synthesize (+ validate) grasps for many objects into resumable shards; export; pack."""
    from .dataset import RichProgress, export_usd, lift_validator, merge, pack, run_dataset

    con = _console()
    if args.action:
        _refuse_unused(args, ["dataset", args.action], DATASET_ACTION_FLAGS[args.action], f"dataset {args.action}")
    else:  # the build reads every flag but export's own (its --out is the dataset folder)
        _refuse_unused(args, ["dataset"], set(vars(args)) - (DATASET_ACTION_FLAGS["export"] - {"out"}), "dataset (building)")
    if args.action == "merge":
        if not args.paths or not args.out:
            raise BimanwarpError("usage: bimanwarp dataset merge SRC [SRC ...] --out DIR  (SRC: dataset folders or `dataset pack` archives)")
        m = merge(args.paths, args.out)
        con.print(f"{args.out}: {len(m.added)} objects added, {len(m.same)} already there (identical shards)"
                  + (f"; still failed: {', '.join(m.failed)}" if m.failed else ""))
        return 0
    if args.action == "pack":
        if len(args.paths) != 2:
            raise BimanwarpError("usage: bimanwarp dataset pack DIR OUT.tar")
        _check_outputs([args.paths[1]], inputs=[args.paths[0]])
        con.print(f"wrote {pack(args.paths[0], args.paths[1])}")
        return 0
    if args.action == "verify":
        if len(args.paths) != 1:
            raise BimanwarpError("usage: bimanwarp dataset verify DIR")
        from .dataset import existing_manifest, verify_dataset

        existing_manifest(args.paths[0])
        res = verify_dataset(args.paths[0])
        bad = {n: p for n, p in res.items() if p}
        for n, p in sorted(bad.items()):
            con.print(f"[red]{n}[/]: {p}")
        con.print(f"{args.paths[0]}: {len(res) - len(bad)} of {len(res)} shards check out"
                  + (" -- rerun the dataset command to redo the others" if bad else ""))
        return 1 if bad else 0
    if args.action == "export":
        if len(args.paths) != 1:
            raise BimanwarpError("usage: bimanwarp dataset export DIR --usd [--names a,b] [--max-grasps N] [--out DEST]")
        if not args.usd:
            raise BimanwarpError("dataset export writes USD, its only format: add --usd")
        _check_folder(args.out, "--out")
        names = None
        if args.names is not None:
            names = list(dict.fromkeys(n.strip() for n in args.names.split(",") if n.strip()))
            if not names:
                raise BimanwarpError("--names names no object (e.g. --names basin_000,tub_000; leave it out for all)")
        for p in export_usd(args.paths[0], names, dest=args.out, layout=args.layout, max_grasps=args.max_grasps):
            con.print(f"wrote {p}")
        return 0
    if args.paths:
        raise BimanwarpError(f"unexpected arguments {args.paths}; did you mean `dataset export`, `dataset pack`, `dataset merge` or `dataset verify`?")
    if not args.out:
        raise BimanwarpError("--out DIR is required")
    if args.grasps_per_object < 1:
        raise BimanwarpError(f"--grasps-per-object must be at least 1, got {args.grasps_per_object}")
    _check_run(args.batch, args.steps, args.seed)
    _check_folder(args.out, "--out")
    cfg = _synthesis_config(args)
    # without --density every object is lifted at its own (a stage prim's physics:density, else 2500), as synth / validate do
    validate_fn = lift_validator(_validation_config(args), device=args.device, object_density=args.density is None) if args.validate else None
    with RichProgress(con) as cb:
        summary = run_dataset(args.objects, args.grasps_per_object, args.out, steps=args.steps, seed=args.seed, device=args.device,
                              validate_fn=validate_fn, batch_size=args.batch, progress=cb, cfg=cfg, diameter=args.diameter,
                              density=args.density, ray_address=args.ray, ray_workers=args.ray_workers, part=args.part)
    con.print(f"{len(summary.names)} object{'s' * (len(summary.names) != 1)}: {len(summary.done)} synthesized, {len(summary.skipped)} reused, "
              f"{len(summary.redone)} redone, {len(summary.failed)} failed; {summary.grasps} grasps in {summary.seconds:.1f} s")
    if summary.clean_rate is not None:
        con.print(f"meeting the energy thresholds: {summary.clean_rate:.1%}")
    if summary.success_rate is not None:
        con.print(f"validation success rate: {summary.success_rate:.1%}")
    for name, err in summary.failed.items():
        con.print(f"[yellow]failed {name}: {err}[/]")
    return 1 if summary.failed else 0


def cmd_experiment(args) -> int:
    from .experiments import run_diversity

    con = _console()
    _check_folder(args.out, "--out")
    _refuse_unused(args, ["experiment", args.name], EXPERIMENT_FLAGS[args.name], f"experiment {args.name}",
                   {n: f"experiment {n}" for n in EXPERIMENT_FLAGS})
    if args.name in ("density", "friction", "baselines", "diameter"):
        from . import experiments as ex

        if args.grasps_per_object < 1:
            raise BimanwarpError(f"--grasps-per-object must be at least 1, got {args.grasps_per_object}")
        t_start = time.perf_counter()
        ex.set_reporter(lambda msg: con.print(f"[dim]{time.perf_counter() - t_start:7.1f} s[/]  {msg}", highlight=False, soft_wrap=True))
        run = {"density": ex.run_density_sweep, "friction": ex.run_friction_sweep, "baselines": ex.run_baselines,
               "diameter": ex.run_diameter_sweep}[args.name]
        table = run(args.objects, args.grasps_per_object, steps=args.steps, device=args.device, out_dir=args.out, seed=args.seed,
                    resume=not args.no_resume)
        con.print(table, markup=False, highlight=False)
        con.print(f"wrote {args.out}/{args.name}.csv and {args.out}/{args.name}.png")
        return 0
    if args.name == "ddpm":
        from .experiments import run_ddpm_eval

        if not args.ckpt or not args.data:
            raise BimanwarpError("experiment ddpm needs --ckpt CKPT and --data DATASET (the shards it was trained on)")
        if args.grasps_per_object < 1:
            raise BimanwarpError(f"--grasps-per-object must be at least 1, got {args.grasps_per_object}")
        objects = None
        if args.train_objects:  # seen objects instead of the held-out ones: does the model reproduce its training data?
            from .ddpm.train import load_checkpoint

            objects = load_checkpoint(args.ckpt, "cpu")[1]["train_objects"][: args.train_objects]
        table = run_ddpm_eval(args.ckpt, args.data, args.grasps_per_object, device=args.device, out_dir=args.out, seed=args.seed,
                              objects=objects, post=_post_config(args), guide=_guide_config(args), max_minutes=args.max_minutes,
                              resume=not args.no_resume,
                              **_sample_selection(args))
        con.print(table, markup=False, highlight=False)
        con.print(f"wrote {args.out}/ddpm.csv and {args.out}/ddpm.png")
        return 0
    if not args.data:
        raise BimanwarpError("--data DIR (a dataset) is required")
    table = run_diversity(args.data, successful=args.successful, out_dir=args.out)
    con.print(table, markup=False, highlight=False)
    con.print(f"wrote {args.out}/diversity.csv and {args.out}/diversity.png")
    return 0


def cmd_view(args) -> int:
    """Serve the local web viewer (viser) for a grasp file, a dataset folder or a recording."""
    from .view import serve

    viewer = serve(args.path, host=args.host, port=args.port, recording=args.recording, result=args.filter)
    if args.port and viewer.port != args.port:
        _console().print(f"[yellow]port {args.port} is taken; serving on {viewer.port}[/]")
    _console().print(f"bimanwarp view: {args.path} at [bold]{viewer.url}[/] (Ctrl-C to stop)")
    viewer.wait()
    return 0


def cmd_render(args) -> int:
    """Offscreen MuJoCo render of N grasps in a grid (PNG)."""
    from .render import render_grid  # first: it picks MuJoCo's OpenGL backend (OSMesa when headless) before mujoco loads

    indices = None
    if args.grasps is not None:
        if args.n is not None:
            raise BimanwarpError("--grasps picks the grasps by index and --n the first N: give one of them")
        try:
            indices = [int(x) for x in args.grasps.split(",") if x.strip()]
        except ValueError:
            raise BimanwarpError(f"--grasps must be comma-separated grasp indices, got {args.grasps!r}") from None
        if not indices:
            raise BimanwarpError("--grasps names no grasp index (e.g. --grasps 0,3)")
        indices = list(dict.fromkeys(indices))  # each grasp once

    from .config import RENDER

    cfg = RENDER
    if args.tile:
        try:
            w, h = (int(x) for x in args.tile.lower().split("x"))
        except ValueError:
            raise BimanwarpError(f"--tile must be WIDTHxHEIGHT in pixels, got {args.tile!r}") from None
        if not (16 <= w <= 4096 and 16 <= h <= 4096):
            raise BimanwarpError(f"--tile must be between 16 and 4096 pixels each way, got {args.tile}")
        cfg = replace(cfg, tile=(w, h))
    if args.cols is not None and args.cols < 1:
        raise BimanwarpError(f"--cols must be at least 1, got {args.cols}")
    dest = args.out or f"{Path(args.path).resolve().stem or 'grasps'}_render.png"  # grasps.usda -> grasps_render.png, here
    _check_outputs([dest], inputs=[args.path])
    out, idx = render_grid(args.path, dest, n=args.n, indices=indices, result=args.filter, object_name=args.object, cols=args.cols,
                           cfg=cfg, contacts=not args.no_contacts)
    _console().print(f"wrote {out}: grasps {', '.join(str(int(i)) for i in idx)}")
    return 0


def _plot_history(history, png, title="", energy_cfg=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .energy import term_weights

    steps = [h[0] for h in history]
    w = term_weights() if energy_cfg is None else term_weights(energy_cfg)  # synth is bimanual; the run's --weight
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    ax.plot(steps, [h[1] for h in history], "k-", lw=2, label="total")
    for name in w:
        vals = [w[name] * h[2][name] for h in history]
        if max(vals) > 0:
            ax.plot(steps, vals, lw=1, label=f"{w[name]:g} x {name}")
    ax.set_yscale("symlog", linthresh=1e-2)
    ax.set_xlabel("MALA step")
    ax.set_ylabel("mean energy over the batch")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)


def _add_object_args(p, pick: bool = True) -> None:
    """--usd | --mesh, --diameter, --density (and --object to pick one prim of a stage)."""
    src = p.add_mutually_exclusive_group()
    src.add_argument("--usd", help="USD stage with object prims (default: the built-in demo scene)")
    src.add_argument("--mesh", help="mesh file (OBJ/STL/PLY/GLB) in metres, or any units with --diameter")
    if pick:
        p.add_argument("--object", help="name of the object prim to use when the stage has several")
    p.add_argument("--diameter", type=float, help="rescale objects to this diameter (m)")
    p.add_argument("--density", type=float, help="override density (kg/m^3)")


def _add_select_arg(p, step: bool = False, ddpm: bool = False) -> None:
    from .config import DEFAULT, SELECT_BY

    if ddpm:
        from .ddpm.sample import POSTPROCESS
    default = POSTPROCESS.select_by if ddpm else DEFAULT.mala.select_by
    p.add_argument("--select-by", choices=SELECT_BY,
                   help="what the oversampling cut keeps: lowest total energy, lowest E_fc, or (check) those passing the validator's "
                        f"penetration/contact check first, then lowest E_fc (default {default})")
    if step:
        p.add_argument("--select-step", type=int, metavar="N",
                       help="make the oversampling cut after step N (default: at the end of the run)")


def _add_weight_arg(p) -> None:
    from dataclasses import asdict

    from .config import DEFAULT

    w = asdict(DEFAULT.energy.weights)
    p.add_argument("--weight", action="append", metavar="NAME=VALUE",
                   help="override one energy weight, repeatable (defaults, the public code's: " +
                        ", ".join(f"{k} {v:g}" for k, v in w.items()) + ")")


def _add_validation_args(p, workers: bool = True) -> None:
    """The validator's flags (``workers``: also --workers; not on dataset, whose Ray workers take the cores)."""
    from .config import CONTACT_PIPELINES, DAMPING_MODES, ENGINES, HESSIAN_MODES, SQUEEZE_RULES

    if workers:
        p.add_argument("--workers", type=int, default=1, metavar="N",
                       help="Warp CPU: the lift test in N processes side by side (default 1; Warp's CPU kernels use one core "
                            "each, so N cores run about N x as fast, the same verdicts)")

    p.add_argument("--protocol", choices=("paper", "strict"), default="paper",
                   help="paper: lift test mu 3, gravity along 6 axes; strict: mu 0.6, squeeze + 10 N/kg external force, < 5 cm and < 15 deg")
    p.add_argument("--friction", type=float, help="override the protocol's friction (default 3.0; strict 0.6)")
    p.add_argument("--close-fingers", type=float, help="close the fingers by this many radians towards their contacts first (default 0: off)")
    p.add_argument("--squeeze-rule", choices=SQUEEZE_RULES,
                   help="how --close-fingers / the strict squeeze closes: contact = contacts pushed 5 mm along their normals "
                        "(strict default), joint = every near joint turns the full step (paper-protocol default)")
    p.add_argument("--target-ramp", type=float, metavar="S", help="seconds over which the PD targets ramp to the closed pose (strict default 0.25; 0 = jump)")
    p.add_argument("--random-rotations", type=int, metavar="K", help="add K random load directions to the six axis-aligned trials")
    p.add_argument("--contacts", choices=CONTACT_PIPELINES, default="mujoco",
                   help="collision detection of the lift test: mujoco (default, every published figure) or newton (Newton's "
                        "pipeline, one pass per control step, 2 mm gap: holds many more grasps; README 'Collision pipeline')")
    p.add_argument("--collide-every", type=int, metavar="K",
                   help="substeps per collision pass: 0 = one per control step, the contacts refreshed on the substeps between "
                        "(default; the verdicts of a pass every substep on 911 of 912 CPU trials), 1 = every substep (the "
                        "figures before 2026-12-24); README 'Collision pipeline'")
    p.add_argument("--damping", choices=DAMPING_MODES,
                   help="where the drives' Kd 10 acts: joint = viscous joint damping, outside the 5 N m clamp (default), drive = "
                        "in the drive, clamped with P (README 'Validation in Newton': unconverged at 8 substeps under MuJoCo-Warp 4)")
    p.add_argument("--substeps", type=int, metavar="N",
                   help="physics steps per 60 Hz control step (default 16, dt 1.04 ms; 8 = the figures before 2026-12-23, twice as fast "
                        "but not converged: marginal grasps slide off; README 'Validation in Newton')")
    p.add_argument("--screen-substeps", type=int, metavar="N",
                   help="screen every trial at N substeps first and re-run at --substeps only those that fail there or "
                        "move more than 1 cm; 0 = off; default -1 (auto): 5 on CUDA under the paper protocol for 1,000 grasps or more, "
                        "else off (the CPU, --protocol strict, fewer grasps). On an H100 at 8,000 grasps 503-506 against 307 grasps/s, every verdict the same "
                        "on 3,500 of 3,500 grasps; README 'Validation in Newton'")
    p.add_argument("--deterministic", action="store_true",
                   help="MuJoCo-Warp's run-to-run determinism on CUDA (canonical contact order, deterministic reductions; "
                        "slower): the same input gives the same bits every run (the CPU does anyway); README 'Validation in Newton'")
    p.add_argument("--hessian", choices=HESSIAN_MODES,
                   help="how MuJoCo-Warp factors each world's 50 x 50 solver Hessian: one_tile = as one tile, mujoco_warp = its own "
                        "choice (blocked past 48), auto = one_tile on every device (CPU 1.07-1.10x, H100 1.05x faster, the same verdicts; "
                        "mujoco_warp past 64 degrees of freedom per world; default auto; the same physics to float32 round-off)")
    p.add_argument("--engine", choices=ENGINES,
                   help="what steps the lift test's physics: mujoco_warp (default, every device: the GPU's code) or mujoco_c "
                        "(MuJoCo C in threads, CPU only: contacts every substep by MuJoCo's own collision code; ~4x faster on a "
                        "few grasps, every verdict the same on 144 demo-basin trials; README 'MuJoCo C on the CPU')")
    p.add_argument("--noslip", type=int, metavar="N",
                   help="N noslip sweeps per substep: contact friction re-solved without the soft model's creep (default 0, every "
                        "published figure; 10 holds many more grasps; README 'Friction creep')")


def build_parser() -> argparse.ArgumentParser:
    from .config import AUGMENTS, DEFAULT, MODEL_KINDS
    ap = argparse.ArgumentParser(prog="bimanwarp", description="Bimanual Shadow Hand grasp synthesis on NVIDIA Warp.")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="show the hand asset and the available devices")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("inspect", help="load objects (USD scene or mesh) and run the batched two-hand model on them")
    _add_object_args(p)
    p.add_argument("--batch", type=int, default=1024, help="random two-hand poses per object (default 1024)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random poses")
    p.add_argument("--device", help='"cpu", "cuda", "cuda:1" (default: CUDA if present)')
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("synth", help="synthesize bimanual grasps (MALA over the grasp energy)")
    _add_object_args(p)
    p.add_argument("--batch", type=int, help="grasps (default 1024 on CUDA, 8 on CPU: the best 8 of 16 chains x 5,000 steps, about a minute on 2 cores)")
    p.add_argument("--steps", type=int, help="MALA steps (default 5000 with --oversample 2; the paper: --steps 10000 --oversample 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", help='"cpu", "cuda", "cuda:1" (default: CUDA if present)')
    p.add_argument("--out", default="grasps.usda", help="output USD (an .npz with the same numbers is written beside it)")
    p.add_argument("--layout", choices=("timeline", "grid"), default="timeline",
                   help="timeline: one grasp per time code; grid: all grasps side by side")
    p.add_argument("--plot", nargs="?", const="", default=None, help="write a PNG of energy vs step (default: next to --out)")
    p.add_argument("--contact-model", choices=("sphere", "point"), default=DEFAULT.energy.contact_model,
                   help="sphere (default): a contact is the capsule around its candidate; point: the candidate point (the paper's code)")
    p.add_argument("--preload", type=float, metavar="M",
                   help=f"aim contacts this deep into the object, penalize penetration only beyond it (default {DEFAULT.energy.preload} m)")
    p.add_argument("--hard-penetration", type=float, metavar="M",
                   help=f"reject MALA proposals that push self/inter-hand penetration past M metres (default {DEFAULT.mala.hard_penetration}; 0 = off)")
    p.add_argument("--oversample", type=float, metavar="K",
                   help="start K x batch chains, keep the batch best by --select-by after --select-step "
                        f"(default {DEFAULT.mala.oversample:g}; 1: off, the paper)")
    _add_select_arg(p, step=True)
    _add_weight_arg(p)
    p.add_argument("--report-every", type=int, default=50, help=argparse.SUPPRESS)
    p.add_argument("--validate", action="store_true", help="then run the Newton lift test + penetration check")
    _add_validation_args(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("validate", help="validate grasps (grasps.usda or .npz) in Newton: lift test + penetration check")
    p.add_argument("grasps", help="a grasp stage written by synth/sample, or its .npz")
    p.add_argument("--device", help='"cpu", "cuda", ... (default: CUDA if present)')
    p.add_argument("--density", type=float, help="the lift test's density (kg/m^3; default: the file's object density, 2500 unless set)")
    p.add_argument("--record", nargs=2, metavar=("N", "OUT"), help="instead: simulate grasp N and write its motion in every trial as time samples to OUT (.usda/.usdc)")
    p.add_argument("--seed", type=int, default=0, help="seed of --random-rotations' directions (synth's --seed gives the same ones)")
    _add_validation_args(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("dataset", help="many objects x many grasps into resumable shards; `dataset export DIR`, `dataset pack DIR OUT.tar`, "
                                       "`dataset merge SRC... --out DIR`, `dataset verify DIR`")
    p.add_argument("action", nargs="?", choices=("export", "pack", "merge", "verify"), help="omit to build or resume a dataset; "
                   "verify DIR: every shard against the manifest (hash, count, config), rc 1 if one is bad")
    p.add_argument("paths", nargs="*")
    p.add_argument("--objects", default="library", help="library[:N], a folder of meshes, a mesh file or a USD stage")
    p.add_argument("--grasps-per-object", type=int, default=1024)
    p.add_argument("--out", help="dataset folder (rerun the same command to resume; merge: the destination; export: the USD folder, default DIR/usd)")
    p.add_argument("--steps", type=int, help="MALA steps (default 5000, see synth --steps)")
    p.add_argument("--batch", type=int, help="grasps per synthesis batch (default: all of an object at once)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--diameter", type=float, help="rescale every object to this diameter (m)")
    p.add_argument("--density", type=float, help="every object's density (kg/m^3) and the lift test's; default: each object's own "
                                                  "(a stage prim's physics:density / mass, else 2500)")
    p.add_argument("--validate", action="store_true", help="run the Newton lift test + penetration check on every grasp")
    p.add_argument("--oversample", type=float, metavar="K", help="synthesize K candidates per kept grasp (see synth --oversample)")
    _add_select_arg(p, step=True)
    _add_weight_arg(p)
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="distribute objects over a Ray cluster (one worker per GPU); no ADDRESS: a local cluster")
    p.add_argument("--ray-workers", type=int, help="Ray workers (default: one per GPU, else per CPU)")
    p.add_argument("--part", metavar="K/N", help="only every N-th object from the K-th (N processes side by side, each with its own --out; then `dataset merge`)")
    _add_validation_args(p, workers=False)
    p.add_argument("--device")
    p.add_argument("--usd", action="store_true", help="export: write USD (the only export format)")
    p.add_argument("--names", help="export: comma-separated object names (default: all)")
    p.add_argument("--max-grasps", type=int, help="export: at most this many grasps per object")
    p.add_argument("--layout", choices=("timeline", "grid"), default="timeline")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("experiment", help="the paper's experiments: diversity of a dataset, the validation sweeps, the DDPM evaluation")
    p.add_argument("name", choices=("diversity", "density", "friction", "baselines", "diameter", "ddpm"))
    p.add_argument("--data", help="diversity: dataset folder")
    p.add_argument("--successful", action="store_true", help="diversity: only validated successful grasps")
    p.add_argument("--objects", default="library:4", help="sweeps: object source (default library:4), scaled to 0.2 m (diameter: 0.1-0.7 m)")
    p.add_argument("--grasps-per-object", type=int, default=8)
    p.add_argument("--steps", type=int, help="MALA steps (default 5000, see synth --steps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device")
    p.add_argument("--out", default="experiments", help="folder for <name>.csv and <name>.png (default ./experiments; sweeps and ddpm keep their finished "
                   "stages in OUT/work/: rerun the same command to resume)")
    p.add_argument("--no-resume", action="store_true", help="sweeps and ddpm: recompute every stage, overwriting OUT/work/")
    p.add_argument("--ckpt", help="ddpm: trained checkpoint (its held-out objects are evaluated)")
    p.add_argument("--oversample", type=float, metavar="K", help="ddpm: draw K x the samples, keep the best by --select-by (see sample)")
    p.add_argument("--train-objects", type=int, metavar="N", help="ddpm: evaluate the first N training objects instead of the held-out ones")
    p.add_argument("--max-minutes", type=float, help="ddpm: start no further object once this budget would be passed; "
                   "the table covers the objects done (and names those left out)")
    _add_post_args(p)
    _add_select_arg(p, ddpm=True)
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser("train-ddpm", help="train BimanGrasp-DDPM on dataset shards (resumes from OUT/last.pt)")
    p.add_argument("--data", required=True, help="dataset folder (shards/*.npz)")
    p.add_argument("--out", required=True, help="checkpoint folder")
    p.add_argument("--steps", type=int, help="training steps in all, a resumed run's included (default 20000)")
    p.add_argument("--batch", type=int, help="grasps per step (default 256)")
    p.add_argument("--lr", type=float, help="AdamW learning rate (default 2e-4)")
    p.add_argument("--lr-final", type=float, help="cosine-decay the learning rate from --lr to this at --steps (default: constant)")
    p.add_argument("--points", type=int, help="object surface points per cloud (default 2048)")
    p.add_argument("--ckpt-every", type=int, help="write OUT/last.pt every N steps (default 1000; also at the end)")
    p.add_argument("--seed", type=int, help="seed of the split, the batches and the noise (default 0)")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast on CUDA")
    p.add_argument("--augment", choices=AUGMENTS, help="turn each object drawn, with its grasps, by a random rotation "
                   "about z or in SO(3) every step (default none)")
    p.add_argument("--widths", help="denoiser block widths, comma-separated (default: ModelConfig.widths, 512,256,128); "
                   "a resumed run must use the checkpoint's")
    p.add_argument("--model", choices=MODEL_KINDS, default="ddpm", help="ddpm: BimanGrasp-DDPM (default); cvae: the paper's CVAE "
                   "baseline (same encoder, data and split; sample / experiment ddpm read either checkpoint)")
    p.add_argument("--latent-dim", type=int, help="cvae: latent dimensions (default 64)")
    p.add_argument("--kl-weight", type=float, help="cvae: weight of the KL term (default 1)")
    p.add_argument("--max-minutes", type=float, help="stop after this much training time, checkpoint written (rerun resumes)")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--device", help="torch device (default: cuda if available)")
    p.set_defaults(func=cmd_train_ddpm)

    p = sub.add_parser("sample", help="sample grasps for an object from a trained DDPM (+ energy post-process)")
    _add_object_args(p)
    p.add_argument("--n", type=int, default=64)
    p.add_argument("--ckpt", required=True, help="checkpoint file or folder")
    p.add_argument("--sampler", choices=("ddpm", "ddim"), default="ddpm", help="ddpm: full chain; ddim: --ddim-steps deterministic steps")
    p.add_argument("--ddim-steps", type=int, metavar="S", help="with --sampler ddim: timesteps of the DDIM chain (default 50)")
    _add_post_args(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device")
    p.add_argument("--out", default="sampled.usda")
    p.add_argument("--layout", choices=("timeline", "grid"), default="timeline")
    p.add_argument("--oversample", type=float, metavar="K", help="draw and post-process K x n samples, keep the n best by --select-by")
    _add_select_arg(p, ddpm=True)
    p.add_argument("--validate", action="store_true", help="then run the Newton lift test + penetration check (as synth --validate)")
    _add_validation_args(p)
    p.set_defaults(func=cmd_sample)

    p = sub.add_parser("view", help="browse grasps in a local web viewer (viser): grasp file, dataset folder or recording")
    p.add_argument("path", help="grasps.usda/.usdc/.npz, a dataset folder, or a recording from `validate --record`")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080; the next free one if taken)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--recording", help="a recording (validate --record N OUT) to play back beside the grasps")
    p.add_argument("--filter", choices=("all", "success", "penetration", "no contact", "slipped"), default="all",
                   help="start with the grasps of this validation result")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("render", help="offscreen render of N grasps in a grid to a PNG (MuJoCo renderer; OSMesa when headless)")
    p.add_argument("path", help="grasps.usda/.usdc/.npz, a dataset folder, or a recording")
    p.add_argument("--out", help="PNG to write (default: <input name>_render.png in the current folder)")
    p.add_argument("--n", type=int, help="how many grasps (the first N after --filter; default 4)")
    p.add_argument("--grasps", help="comma-separated grasp indices instead of --n")
    p.add_argument("--filter", choices=("all", "success", "penetration", "no contact", "slipped"), default="all")
    p.add_argument("--object", help="dataset folder: which object (default: the first)")
    p.add_argument("--cols", type=int, help="grid columns (default: about sqrt(N))")
    p.add_argument("--tile", help="tile size WIDTHxHEIGHT in pixels (default 480x400)")
    p.add_argument("--no-contacts", action="store_true", help="leave out the contact points and normals")
    p.set_defaults(func=cmd_render)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .device import quiet_warp

    quiet_warp()
    try:
        return int(args.func(args) or 0)
    except BimanwarpError as e:
        print(f"bimanwarp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: one line, not a traceback through Warp's code generation
        resume = " (finished shards / checkpoints are kept: run the same command again to resume)" if args.command in ("dataset", "train-ddpm", "experiment") else ""
        print(f"bimanwarp: interrupted{resume}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
