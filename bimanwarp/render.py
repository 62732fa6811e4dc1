"""Offscreen renders of grasps: ``bimanwarp render grasps.usda --out grid.png``.

MuJoCo's renderer (``mujoco.Renderer``, already a dependency through newton[sim]) draws one tile
per grasp; the tiles are laid out in a grid and labelled with matplotlib. On a machine without
a display it runs on OSMesa (software OpenGL; Debian package ``libosmesa6``) or, where OSMesa is
not installed, on EGL (a GPU's driver, or Mesa's software EGL: ``libegl1``): this module sets
``MUJOCO_GL`` to ``osmesa`` (or ``egl``) when it is unset and there is no ``DISPLAY``, which must
happen before anything imports mujoco -- so import this module (or run the CLI) first. PyOpenGL
is a dependency of bimanwarp (MuJoCo 4 no longer brings it).

The scene is one MuJoCo model: the object mesh (static), one mocap body per hand link carrying
that link's visual meshes (the left hand's reflected, from :func:`bimanwarp.hand.visual_meshes`),
placed by :meth:`bimanwarp.hand.HandPair.forward`, and mocap markers for the contacts (spheres)
and the object's inward surface normal at each (thin capsules), plus a floor under each grasp.
"""

from __future__ import annotations

import os
import sys


def headless_gl() -> str:
    """The headless OpenGL backend to ask MuJoCo for: ``osmesa`` where libOSMesa is installed,
    else ``egl`` where libEGL is (else ``osmesa``, whose missing library the error then names)."""
    from ctypes.util import find_library

    if find_library("OSMesa"):
        return "osmesa"
    return "egl" if find_library("EGL") else "osmesa"


if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and "mujoco" not in sys.modules:
    os.environ["MUJOCO_GL"] = headless_gl()

from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from .config import LOOK, RENDER, RenderConfig, SceneLook  # noqa: E402
from .device import host_device  # noqa: E402
from .errors import BimanwarpError  # noqa: E402


def _mujoco():
    try:
        import mujoco
    except Exception as e:  # noqa: BLE001 - ImportError, or PyOpenGL failing to load the requested GL library
        raise BimanwarpError(f"cannot import mujoco with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} ({type(e).__name__}: {e}); "
                             "headless machines need OSMesa or EGL: apt-get install libosmesa6 (or libegl1)") from None
    if not hasattr(mujoco, "Renderer") or not hasattr(mujoco, "GLContext"):
        gl = os.environ.get("MUJOCO_GL", "")
        raise BimanwarpError(
            f"MuJoCo has no OpenGL context (MUJOCO_GL={gl!r}): on a machine without a display install OSMesa "
            "(apt-get install libosmesa6) or EGL (libegl1) and set MUJOCO_GL=osmesa (or egl) before mujoco is imported")
    return mujoco


def _rgba(rgb, a: float = 1.0) -> list[float]:
    return [c / 255.0 for c in rgb] + [a]


def _quat_z_to(d: np.ndarray) -> np.ndarray:
    """(w, x, y, z) turning +z onto the unit vector d."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ d)
    if c < -1 + 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.r_[1.0 + c, np.cross(z, d)]
    return q / np.linalg.norm(q)


@dataclass
class GraspScene:
    """A compiled MuJoCo model of an object, two hands and contact markers, posed per grasp."""

    model: object
    data: object
    link_mocap: np.ndarray  # (2, NB) mocap index of each link
    contact_mocap: np.ndarray  # (K,) mocap index of each contact marker
    floor_mocap: int
    object_vertices: np.ndarray


def build_scene(object_vertices: np.ndarray, object_faces: np.ndarray, hands, n_contacts: int = 8, look: SceneLook = LOOK,
                size: tuple[int, int] = RENDER.tile) -> GraspScene:
    """The MuJoCo model (MjSpec) for one object and a hand pair; see the module doc."""
    mujoco = _mujoco()
    from .hand import SIDES, visual_meshes

    spec = mujoco.MjSpec()
    spec.modelname = "bimanwarp_render"
    spec.visual.global_.offwidth, spec.visual.global_.offheight = int(size[0]), int(size[1])
    spec.visual.quality.shadowsize = 4096
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    spec.visual.rgba.haze = [1.0, 1.0, 1.0, 1.0]
    spec.stat.extent = 1.0
    mats = {"object": _rgba(look.object_color), "right": _rgba(look.hand_colors[0]), "left": _rgba(look.hand_colors[1]),
            "contact": _rgba(look.contact_color), "normal": _rgba(look.normal_color)}
    for name, rgba in mats.items():
        m = spec.add_material(name=name)
        m.rgba, m.specular, m.shininess = rgba, 0.3, 0.4
    tex = spec.add_texture(name="floor", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                           width=256, height=256, rgb1=[0.94, 0.94, 0.95], rgb2=[0.90, 0.91, 0.92])
    fm = spec.add_material(name="floor")
    fm.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    fm.texrepeat, fm.texuniform, fm.reflectance, fm.emission = [8, 8], True, 0.0, 0.25
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     width=256, height=256, rgb1=[1.0, 1.0, 1.0], rgb2=[0.92, 0.94, 0.97])

    def mesh(name: str, v: np.ndarray, f: np.ndarray) -> None:
        m = spec.add_mesh(name=name)
        m.uservert = np.asarray(v, np.float64).ravel().tolist()
        m.userface = np.asarray(f, np.int32).ravel().tolist()

    def static(body, **kw):
        g = body.add_geom(**kw)
        g.contype = g.conaffinity = 0
        return g

    wb = spec.worldbody
    mesh("object", object_vertices, object_faces)
    static(wb, type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object", material="object")
    for name, pos, direction, shadow, diffuse in (("key", [0.6, -0.6, 1.6], [-0.35, 0.35, -1.0], True, 0.55),
                                                   ("fill", [-0.8, 0.5, 1.0], [0.6, -0.3, -0.8], False, 0.25)):
        light = wb.add_light(name=name, pos=pos, dir=direction, castshadow=shadow)
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        light.diffuse, light.specular = [diffuse] * 3, [0.2 if shadow else 0.0] * 3
    names: list[str] = []

    def mocap(name: str):
        names.append(name)
        return wb.add_body(name=name, mocap=True)

    floor = mocap("floor")
    static(floor, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], material="floor")  # size 0: drawn infinite
    done: dict[tuple, str] = {}
    for h, side in enumerate(SIDES):
        hs = hands.hands[h].spec
        bodies = [mocap(f"{side}/{b}") for b in hs.body_names]
        for i, vm in enumerate(visual_meshes(hs)):
            if vm.key not in done:
                done[vm.key] = f"{side}_mesh{len(done)}"
                mesh(done[vm.key], vm.vertices, vm.faces)
            static(bodies[vm.body], type=mujoco.mjtGeom.mjGEOM_MESH, meshname=done[vm.key], material=side, pos=vm.pos, quat=vm.quat)
    for k in range(n_contacts):
        b = mocap(f"contact{k}")
        static(b, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[look.contact_radius, 0, 0], material="contact")
        static(b, type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.0015, look.normal_length / 2, 0], pos=[0, 0, look.normal_length / 2],
               material="normal")
    try:
        model = spec.compile()
    except Exception as e:  # noqa: BLE001 - MuJoCo compile errors carry their own message
        raise BimanwarpError(f"cannot build the render scene: {e}") from None
    ids = {n: model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)] for n in names}
    nb = hands.n_bodies
    link = np.array([[ids[f"{side}/{b}"] for b in hands.hands[h].spec.body_names] for h, side in enumerate(SIDES)]).reshape(2, nb)
    return GraspScene(model=model, data=mujoco.MjData(model), link_mocap=link,
                      contact_mocap=np.array([ids[f"contact{k}"] for k in range(n_contacts)], dtype=int), floor_mocap=int(ids["floor"]),
                      object_vertices=np.asarray(object_vertices, np.float64))


def pose_scene(scene: GraspScene, posed) -> tuple[np.ndarray, float]:
    """Move the mocap bodies to a :class:`bimanwarp.view.PosedGrasp`; returns the centre and radius of what is shown."""
    mujoco = _mujoco()
    d = scene.data
    tf = posed.body_tf
    for h in range(2):
        d.mocap_pos[scene.link_mocap[h]] = tf[h, :, :3]
        d.mocap_quat[scene.link_mocap[h]] = np.concatenate([tf[h, :, 6:7], tf[h, :, 3:6]], axis=1)
    far = np.array([0.0, 0.0, -100.0])
    for k, mid in enumerate(scene.contact_mocap):
        if k < len(posed.contacts):
            d.mocap_pos[mid], d.mocap_quat[mid] = posed.contacts[k], _quat_z_to(posed.normals[k])
        else:
            d.mocap_pos[mid], d.mocap_quat[mid] = far, (1.0, 0.0, 0.0, 0.0)
    pts = np.concatenate([scene.object_vertices, tf[list(posed.active), :, :3].reshape(-1, 3)])  # not a parked hand
    lo, hi = pts.min(0), pts.max(0)
    d.mocap_pos[scene.floor_mocap] = (0.0, 0.0, lo[2] - 0.03)
    mujoco.mj_kinematics(scene.model, d)
    centre = (lo + hi) / 2
    return centre, float(np.max(np.linalg.norm(pts - centre, axis=1)))


def render_tiles(src, indices, cfg: RenderConfig = RENDER, look: SceneLook = LOOK, contacts: bool = True, hands=None) -> list[np.ndarray]:
    """One (H, W, 3) uint8 image per grasp ``indices`` of a :class:`bimanwarp.view.GraspSource`."""
    mujoco = _mujoco()
    from .hand import HandPair
    from .view import pose_grasps

    hands = hands or HandPair(device=host_device())
    g = src.grasps
    k = g.contacts.shape[1] if contacts and src.has_contacts else 0
    scene = build_scene(g.object_vertices, g.object_faces, hands, n_contacts=max(k, 1), look=look, size=cfg.tile)
    posed = pose_grasps(hands, src, indices)
    w, h = cfg.tile
    try:
        renderer = mujoco.Renderer(scene.model, height=int(h), width=int(w))
    except Exception as e:  # noqa: BLE001 - no OpenGL context (OSMesa missing, ...)
        raise BimanwarpError(f"cannot start MuJoCo's offscreen renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}): {e}") from None
    opt = mujoco.MjvOption()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    fov = float(scene.model.vis.global_.fovy)
    tiles = []
    try:
        for p in posed:
            if not k:
                p.contacts, p.normals = p.contacts[:0], p.normals[:0]
            centre, radius = pose_scene(scene, p)
            cam.lookat[:] = centre
            cam.distance = cfg.fit * (radius + cfg.margin) / np.sin(np.radians(fov) / 2)
            cam.azimuth, cam.elevation = cfg.azimuth, cfg.elevation
            renderer.update_scene(scene.data, camera=cam, scene_option=opt)
            tiles.append(renderer.render().copy())
    finally:
        renderer.close()
    return tiles


def _label(src, i: int) -> str:
    meta = src.grasps.meta
    if "recording" in meta:  # a recording's one grasp: the index it had in its grasp file, and how far the object moved
        moved = src.validation.get("max_displacement") if src.validation else None
        return "  ·  ".join([f"grasp {meta.get('grasp_index', i)} (recording)"]
                            + ([f"moved {float(moved[0]) * 1e3:.1f} mm"] if moved is not None else []))
    parts = [f"grasp {i}"]
    if np.isfinite(src.grasps.energy[i]):
        parts.append(f"E {src.grasps.energy[i]:.3g}")
    res = src.results()
    if res is not None:
        parts.append(str(res[i]))
    return "  ·  ".join(parts)


def save_grid(tiles: list[np.ndarray], labels: list[str], out: str | Path, cols: int | None = None, title: str | None = None,
              dpi: int = RENDER.dpi) -> Path:
    """Lay the tiles out in a grid (``cols`` columns, default ≈ √N), label each, and write a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(tiles)
    cols = int(cols or int(np.ceil(np.sqrt(n))))
    rows = int(np.ceil(n / cols))
    h, w = tiles[0].shape[:2]
    top = 28 if title else 0
    fig = plt.figure(figsize=(cols * w / dpi, (rows * h + top) / dpi), dpi=dpi)
    H = rows * h + top
    for i, (img, lab) in enumerate(zip(tiles, labels)):
        r, c = divmod(i, cols)
        ax = fig.add_axes([c / cols, 1 - (top + (r + 1) * h) / H, 1 / cols, h / H])
        ax.imshow(img, interpolation="nearest")
        ax.set_axis_off()
        ax.text(0.02, 0.97, lab, transform=ax.transAxes, va="top", ha="left", fontsize=10, color="#222222",
                bbox=dict(facecolor="white", alpha=0.75, edgecolor="none", pad=2.5))
    if title:
        fig.text(0.5, 1 - 0.5 * top / H, title, ha="center", va="center", fontsize=11, color="#111111")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, facecolor="white", pil_kwargs={"optimize": True})
    plt.close(fig)
    return out


def pick_grasps(src, n: int | None = None, indices=None, result: str = "all") -> np.ndarray:
    """The grasps to draw: ``indices`` if given, else the first ``n`` (default RENDER.n) whose validation result is ``result``."""
    if indices is not None:
        idx = np.asarray(list(indices), dtype=int)
        if idx.size == 0:
            raise BimanwarpError("--grasps: give at least one grasp index")
        bad = idx[(idx < 0) | (idx >= len(src.grasps))]
        if bad.size:
            raise BimanwarpError(f"--grasps: index {int(bad[0])} is out of range [0, {len(src.grasps)})")
        if result != "all":
            raise BimanwarpError("give either --grasps or --filter, not both")
        return idx
    n = RENDER.n if n is None else int(n)
    if n < 1:
        raise BimanwarpError(f"--n must be at least 1, got {n}")
    sel = src.select(result)
    if sel.size == 0:
        raise BimanwarpError(f"{src.path or src.name}: no grasp with validation result {result!r}")
    return sel[:n]


def render_grid(path: str | Path, out: str | Path, n: int | None = None, indices=None, result: str = "all", object_name: str | None = None,
                cols: int | None = None, cfg: RenderConfig = RENDER, contacts: bool = True, title: bool = True) -> tuple[Path, np.ndarray]:
    """Render grasps of a grasp file / dataset folder / recording into one PNG; returns (path, grasp indices)."""
    from .view import Sources

    out = Path(out)
    if out.suffix.lower() != ".png":
        raise BimanwarpError(f"--out must end in .png, got {out}")
    src = Sources(path).get(object_name)
    idx = pick_grasps(src, n, indices, result)
    tiles = render_tiles(src, idx, cfg=cfg, contacts=contacts)
    head = f"{src.name}: {len(idx)} of {len(src.grasps)} grasps" + ("" if result == "all" else f" ({result})") if title else None
    return save_grid(tiles, [_label(src, int(i)) for i in idx], out, cols=cols, title=head, dpi=cfg.dpi), idx


__all__ = ["GraspScene", "build_scene", "pick_grasps", "pose_scene", "render_grid", "render_tiles", "save_grid"]
