"""What one control step of the lift test allocates, by call site (Warp CPU).

    python docs/experiments_cpu/kept_scratch/allocs.py GRASPS [off]

GRASPS grasps of the demo grasps (.devstage/run/demo_grasps.npz, else the built-in demo basin's first synthesized
ones) in 6 x GRASPS worlds; "off": LiftProtocol.kept_scratch=False (MuJoCo-Warp's contexts allocated at every call).
Counts Warp's CPU allocator during the second one-step run (the first builds what is kept).
"""
import collections
import sys
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np
import warp as wp

wp.config.quiet = True
import warp._src.context as wctx  # noqa: E402

from bimanwarp.config import DEFAULT_VALIDATION  # noqa: E402
from bimanwarp.grasps import GraspSet  # noqa: E402
from bimanwarp.hand import HandPair  # noqa: E402
from bimanwarp.objects import ObjectModel  # noqa: E402
from bimanwarp.validate import LiftTest  # noqa: E402

G = int(sys.argv[1]) if len(sys.argv) > 1 else 2
kept = not (len(sys.argv) > 2 and sys.argv[2] == "off")
cfg = replace(DEFAULT_VALIDATION, lift=replace(DEFAULT_VALIDATION.lift, kept_scratch=kept))
hands = HandPair(device="cpu")
npz = Path(".devstage/run/demo_grasps.npz")
if npz.is_file():
    gs = GraspSet.load_npz(npz)
    obj = ObjectModel(gs.object_name, gs.object_vertices, gs.object_faces, gs.object_density, gs.object_friction,
                      gs.object_scale, np.zeros(3), [])
    pose = gs.pose[:G]
else:
    from bimanwarp.assets import demo_scene_path
    from bimanwarp.optimize import synthesize
    from bimanwarp.usd import load_scene_objects

    obj = load_scene_objects(demo_scene_path())[0]
    pose = synthesize(obj, G, steps=50, seed=0, device="cpu", hands=hands).pose
lift = LiftTest(obj, hands, G, cfg, device="cpu")
lift.run(pose, steps=1)
size, count = collections.Counter(), collections.Counter()
orig = wctx.CpuDefaultAllocator.allocate


def allocate(self, n):
    frames = [f for f in traceback.extract_stack()[:-1] if "/warp/_src" not in f.filename][-2:]
    key = " <- ".join(f"{f.filename.split('site-packages/')[-1]}:{f.lineno}:{f.name}" for f in reversed(frames))
    size[key] += n
    count[key] += 1
    return orig(self, n)


wctx.CpuDefaultAllocator.allocate = allocate
lift.run(pose, steps=1)
wctx.CpuDefaultAllocator.allocate = orig
total = sum(size.values())
print(f"kept_scratch={kept} worlds={lift.n_worlds} MB per control step {total / 1e6:.3f}, per world {total / 1e6 / lift.n_worlds:.4f}, "
      f"allocations {sum(count.values())}")
for k, v in size.most_common(12):
    print(f"{v / 1e6 / lift.n_worlds:8.4f} MB/world x{count[k]:4d}  {k}")
