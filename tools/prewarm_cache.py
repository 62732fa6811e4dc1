#!/usr/bin/env python3
"""Fill the object cache (repaired meshes, CoACD pieces) ahead of a GPU session.

    BIMANWARP_CACHE=.devstage/cache python tools/prewarm_cache.py --objects library:20 --demo

CoACD runs on one CPU core: 0-42 s per library object at 0.3 m (library:20: ~5 min in all).
Done here once, a GPU machine that receives the cache (``tools/device_run.sh`` copies
``.devstage/cache`` into its ``$BIMANWARP_CACHE``) skips it. Entries are keyed by the mesh's content hash, so only
identical meshes hit. Prints one line per object.
"""

from __future__ import annotations

import argparse
import os
import time

import warp as wp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="library:20", help="any dataset --objects source (default library:20)")
    ap.add_argument("--diameter", type=float, default=None, help="as dataset --diameter (default: the library's 0.3 m)")
    ap.add_argument("--demo", action="store_true", help="also the demo scene's object")
    ap.add_argument("--part", default="0/1", help="K/N: every N-th object from the K-th (run N processes side by side)")
    args = ap.parse_args()

    from bimanwarp.config import DEFAULT_VALIDATION
    from bimanwarp.device import quiet_warp
    from bimanwarp.library import cache_dir, list_objects
    from bimanwarp.validate import convex_decomposition

    quiet_warp()
    wp.init()
    from bimanwarp.dataset import select_part

    share = select_part(list_objects(args.objects, diameter=args.diameter), args.part)  # the same K/N as dataset --part
    loaders = []
    if args.demo and select_part(["demo"], args.part):  # the demo object goes with part 0
        from bimanwarp.assets import demo_scene_path
        from bimanwarp.usd import load_scene_objects

        loaders.append(("demo", lambda: load_scene_objects(demo_scene_path())[0]))
    loaders += [(e.name, e.load) for e in share]
    print(f"cache: {cache_dir('coacd').parent} (BIMANWARP_CACHE={os.environ.get('BIMANWARP_CACHE', 'unset')})", flush=True)
    for name, load in loaders:
        t = time.perf_counter()
        parts = convex_decomposition(load(), DEFAULT_VALIDATION.decomposition)
        print(f"{name}: {len(parts)} convex pieces, {time.perf_counter() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()
