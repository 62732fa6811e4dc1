"""The ``bimanwarp`` command."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from .errors import BimanwarpError


def _console():
    from rich.console import Console

    return Console()


def _load_objects(args):
    from .assets import demo_scene_path
    from .objects import load_object
    from .usd import load_scene_objects

    if args.mesh:
        return [load_object(args.mesh, diameter=args.diameter, density=args.density)]
    return load_scene_objects(args.usd or demo_scene_path(), diameter=args.diameter)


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
    device = resolve_device(args.device)
    objs = _load_objects(args)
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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="bimanwarp", description="Bimanual Shadow Hand grasp synthesis on NVIDIA Warp.")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="show the hand asset and the available devices")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("inspect", help="load objects (USD scene or mesh) and run the batched two-hand model on them")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--usd", help="USD stage with object prims (default: the built-in demo scene)")
    src.add_argument("--mesh", help="mesh file (OBJ/STL/PLY/GLB) in metres, or any units with --diameter")
    p.add_argument("--diameter", type=float, help="rescale objects to this diameter (m)")
    p.add_argument("--density", type=float, help="override density (kg/m^3)")
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", help='"cpu", "cuda", "cuda:1" (default: CUDA if present)')
    p.set_defaults(func=cmd_inspect)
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
