#!/usr/bin/env python3
"""Write usd_assets/scenes/demo.usda: one object prim, a tapered basin (~0.33 m across).

Built procedurally with manifold3d (outer frustum minus inner frustum), so the asset has no
upstream licence. Run once; the output is committed.
"""

from pathlib import Path

import manifold3d
import numpy as np

from bimanwarp.usd import write_object_stage

OUT = Path(__file__).resolve().parents[1] / "usd_assets" / "scenes" / "demo.usda"


def basin(height=0.11, r_bottom=0.11, r_top=0.16, wall=0.01, segments=64):
    outer = manifold3d.Manifold.cylinder(height, r_bottom, r_top, segments)
    inner = manifold3d.Manifold.cylinder(height, r_bottom - wall, r_top - wall, segments).translate((0, 0, wall))
    m = (outer - inner).to_mesh()
    return np.asarray(m.vert_properties)[:, :3].astype(np.float64), np.asarray(m.tri_verts)


if __name__ == "__main__":
    v, f = basin()
    write_object_stage(OUT, [("basin", v, f, {"density": 2500.0, "friction": 3.0})])
    print(f"wrote {OUT}: {len(v)} vertices, {len(f)} triangles")
