"""See the grasps: load grasp files for viewing, pose them, and a local web viewer (viser).

``bimanwarp view PATH`` takes a grasp stage (``.usda`` / ``.usdc`` / ``.usd`` from ``synth``,
``sample`` or ``dataset export``), a grasp ``.npz`` (or a dataset shard), a dataset folder
(``manifest.json`` + ``shards/``) or a lift-test recording (``validate --record``), and serves a
three.js viewer on ``http://127.0.0.1:PORT`` (viser). It shows the object and both hands of one
grasp at a time (the right hand's visual meshes, the left hand's reflected ones, posed by
:meth:`bimanwarp.hand.HandPair.forward`), a slider and Prev / Next buttons (also the arrow keys)
to step through them, a filter by validation result (success / penetration / no contact /
slipped, read from the ``valid`` arrays that ``validate`` writes), the grasp's energy terms and
validation numbers in the side panel, its 8 contacts (red points) with the object's inward
surface normal at each (green arrows), and playback of a recording.

The server only ever sends scene data over its websocket; its HTTP side serves viser's bundled
client (one ``index.html``) and nothing else, in particular not the files it was given
(``tests/test_view.py`` checks path-traversal requests).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .config import LOOK, VIEW, SceneLook, ViewConfig
from .device import host_device
from .errors import BimanwarpError

if TYPE_CHECKING:  # the viewer imports grasps (and Warp) only when it loads a file
    from .grasps import GraspSet

#: filter choices; a grasp's validation ``reason`` "ok" is shown as "success"
FILTERS = ("all", "success", "penetration", "no contact", "slipped")
GRASP_SUFFIXES = (".usda", ".usdc", ".usd", ".npz")


# ----------------------------------------------------------------------------- inputs
@dataclass
class GraspSource:
    """The grasps of one object as the viewer and the renderer see them."""

    name: str
    grasps: GraspSet
    validation: dict[str, np.ndarray] = field(default_factory=dict)  # keys without "valid_", e.g. success, reason
    path: Path | None = None
    has_contacts: bool = True  # False for a recording's grasp (a recording stores no contacts)

    def results(self) -> np.ndarray | None:
        """(B,) str validation result per grasp ("success", "penetration", "no contact", "slipped"); None if not validated."""
        r = self.validation.get("reason")
        if r is None:
            ok = self.validation.get("success")
            return None if ok is None else np.where(np.asarray(ok, bool), "success", "failed")
        return np.where(np.asarray(r).astype(str) == "ok", "success", np.asarray(r).astype(str))

    def select(self, result: str) -> np.ndarray:
        """Indices of the grasps whose validation result is ``result`` (one of :data:`FILTERS`)."""
        if result not in FILTERS:
            raise BimanwarpError(f"unknown filter {result!r} (choose from {', '.join(FILTERS)})")
        n = len(self.grasps)
        if result == "all":
            return np.arange(n)
        res = self.results()
        if res is None:
            shard = self.path is not None and Path(self.path).parent.name == "shards"
            raise BimanwarpError(f"{self.path or self.name}: the grasps are not validated, so they cannot be filtered by {result!r} "
                                 + ("(build the dataset with `bimanwarp dataset ... --validate`)" if shard else "(run `bimanwarp validate` first)"))
        return np.flatnonzero(res == result)


def _npz_validation(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k[len("valid_"):]: z[k] for k in z.files if k.startswith("valid_")}


def _checked(src: GraspSource) -> GraspSource:
    n = len(src.grasps)
    for k, v in src.validation.items():
        if len(np.atleast_1d(v)) != n:
            raise BimanwarpError(f"{src.path}: validation array {k!r} has {len(np.atleast_1d(v))} entries for {n} grasps")
    return src


def is_dataset(path: Path) -> bool:
    return path.is_dir() and ((path / "manifest.json").is_file() or (path / "shards").is_dir())


def dataset_objects(path: Path) -> list[str]:
    """Finished objects of a dataset folder (BimanwarpError if it is not one or has none)."""
    from .dataset import read_manifest

    if not is_dataset(path):
        raise BimanwarpError(f"{path}: a folder, but not a bimanwarp dataset (no manifest.json or shards/)")
    names = sorted(read_manifest(path)["objects"])
    if not names:
        raise BimanwarpError(f"{path}: the dataset has no finished objects yet")
    return names


def load_dataset_object(path: Path, name: str) -> GraspSource:
    from .dataset import iter_shards

    sh = next(iter_shards(path, [name]))
    return _checked(GraspSource(name=name, grasps=sh.grasps, validation=dict(sh.validation), path=Path(path) / "shards" / f"{name}.npz"))


def is_recording(path: Path) -> bool:
    """Whether a USD file holds a lift-test recording (not a grasp stage)."""
    from pxr import Sdf

    if path.suffix not in (".usda", ".usdc", ".usd") or not path.is_file():
        return False
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
    except Exception:  # noqa: BLE001 - unreadable: let the grasp reader report it
        return False
    return layer is not None and bool(layer.GetPrimAtPath("/World/recording"))


def recording_source(rec) -> GraspSource:
    """The recorded grasp as a one-grasp source (no contacts or energy: a recording does not store them)."""
    from .grasps import GraspSet

    g = GraspSet(pose=rec.pose[None], contacts=np.zeros((1, 8), np.int32), energy=np.full(1, np.nan, np.float32), terms={},
                 object_name=rec.object_name, object_vertices=rec.object_vertices, object_faces=rec.object_faces,
                 object_density=float("nan"), object_friction=float("nan"), object_scale=1.0,
                 meta={"recording": str(rec.path), "grasp_index": int(rec.grasp_index)})
    moved = rec.displacement.max()
    return GraspSource(name=rec.object_name, grasps=g, path=rec.path, has_contacts=False,
                       validation={"displacement": rec.displacement[None], "max_displacement": np.array([moved])})


def load_grasp_file(path: str | Path) -> GraspSource:
    """One grasp stage or ``.npz`` (with its validation arrays, if any) as a :class:`GraspSource`."""
    from .grasps import GraspSet
    from .usd import read_grasp_arrays, read_grasps

    path = Path(path)
    if not path.exists():
        raise BimanwarpError(f"{path}: no such file or folder")
    if path.suffix not in GRASP_SUFFIXES:
        raise BimanwarpError(f"{path}: expected a grasp stage (.usda, .usdc, .usd), a grasp .npz or a dataset folder")
    if path.suffix == ".npz":
        g = GraspSet.load_npz(path)
        return _checked(GraspSource(name=g.object_name, grasps=g, validation=_npz_validation(path), path=path))
    g = read_grasps(path)
    val = read_grasp_arrays(path)
    npz = path.with_suffix(".npz")
    if not val and npz.is_file():
        try:
            val = _npz_validation(npz)
        except (OSError, ValueError):
            val = {}
        if val and len(np.atleast_1d(next(iter(val.values())))) != len(g):
            val = {}  # an .npz of other grasps beside it: ignore
    return _checked(GraspSource(name=g.object_name, grasps=g, validation=val, path=path))


class Sources:
    """What ``view`` / ``render`` were given: one grasp file, a dataset folder (one source per
    object, loaded on first use) or a recording."""

    def __init__(self, path: str | Path):
        from .usd import read_recording

        self.path = Path(path)
        self.recording = None
        self._cache: dict[str, GraspSource] = {}
        if not self.path.exists():
            raise BimanwarpError(f"{self.path}: no such file or folder")
        if self.path.is_dir():
            self.names = dataset_objects(self.path)
        elif is_recording(self.path):
            self.recording = read_recording(self.path)
            src = recording_source(self.recording)
            self.names, self._cache[src.name] = [src.name], src
        else:
            src = load_grasp_file(self.path)
            self.names, self._cache[src.name] = [src.name], src

    def get(self, name: str | None = None) -> GraspSource:
        name = self.names[0] if name is None else name
        if name not in self.names:
            raise BimanwarpError(f"{self.path}: no object {name!r} (have: {', '.join(self.names)})")
        if name not in self._cache:
            self._cache[name] = load_dataset_object(self.path, name)
        return self._cache[name]

    def attach_recording(self, path: str | Path) -> None:
        """Play ``path`` back beside these grasps: it must be a recording of one of them (its object,
        and the pose of the grasp it names), else BimanwarpError."""
        from .usd import read_recording

        if self.recording is not None:
            raise BimanwarpError(f"{self.path}: is a recording already (view it alone, or give the grasp file it was made from)")
        rec = read_recording(path)
        if rec.object_name not in self.names:
            raise BimanwarpError(f"{path}: a recording of {rec.object_name!r}, not of an object of {self.path} "
                                 f"(have: {', '.join(self.names)})")
        g = self.get(rec.object_name).grasps
        i = int(rec.grasp_index)
        if not (0 <= i < len(g) and np.allclose(g.pose[i], rec.pose, atol=1e-5)):
            raise BimanwarpError(f"{path}: a recording of grasp {i} of {rec.object_name!r}, which is not grasp {i} of {self.path} "
                                 "(record it from this file: validate FILE --record N OUT)")
        self.recording = rec


# ----------------------------------------------------------------------------- posing
def closest_points_on_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point and the outward face normal there, for a few (P, 3) points (exact,
    brute force over the triangles: P x F work, meant for the 8 contacts of a grasp)."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]  # (P, 1, 3)
    a, b, c = (vertices[faces[:, i]][None] for i in range(3))  # (1, F, 3)
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
    bp = p - b
    d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
    cp = p - c
    d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v, w = vb / den, vc / den  # interior (barycentric); Ericson's region tests below, first match wins
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        regions = [  # (mask, v, w) in Ericson's order
            ((d1 <= 0) & (d2 <= 0), 0.0, 0.0),  # vertex A
            ((d3 >= 0) & (d4 <= d3), 1.0, 0.0),  # vertex B
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), d1 / (d1 - d3), 0.0),  # edge AB
            ((d6 >= 0) & (d5 <= d6), 0.0, 1.0),  # vertex C
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0.0, d2 / (d2 - d6)),  # edge AC
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 1.0 - t_bc, t_bc),  # edge BC
        ]
        for mask, vv, ww in reversed(regions):
            v, w = np.where(mask, vv, v), np.where(mask, ww, w)
    q = a + v[..., None] * ab + w[..., None] * ac  # (P, F, 3)
    dist = np.sum((q - p) ** 2, -1)
    dist = np.where(np.isfinite(dist), dist, np.inf)  # degenerate triangles
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(best))
    n = np.cross(ab[0], ac[0])[best]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return q[rows, best], n


@dataclass
class PosedGrasp:
    """One grasp ready to draw (object frame, metres)."""

    body_tf: np.ndarray  # (2, NB, 7) link p + quaternion x y z w, hands in SIDES order
    contacts: np.ndarray  # (K, 3) contact points on the hands
    normals: np.ndarray  # (K, 3) the object's inward surface normal at the closest point to each contact
    contact_side: np.ndarray  # (K,) 0 right, 1 left
    #: the hands the grasp uses ((0,) / (1,) for a single-hand baseline, whose other hand is parked far away)
    active: tuple[int, ...] = (0, 1)


def pose_grasps(hands, src: GraspSource, indices) -> list[PosedGrasp]:
    """Link transforms (:meth:`HandPair.forward`), contact points and normals of grasps ``indices``."""
    idx = np.atleast_1d(np.asarray(indices, dtype=int))
    g = src.grasps
    if idx.size == 0:
        return []
    if idx.min() < 0 or idx.max() >= len(g):
        raise BimanwarpError(f"grasp index out of range [0, {len(g)}): {idx.tolist()}")
    # the contact as the energy that made the grasp measured it: a capsule sphere's point nearest
    # the object ("sphere") or the candidate point itself ("point"; files from before the option)
    from .energy import contact_geometry

    name, radius = contact_geometry(hands, g.meta.get("config", {}).get("energy", {}).get("contact_model", "point"))
    radius = radius.astype(np.float64)
    st = hands.forward(g.pose[idx], points=(name,))
    tf = st.body_tf.numpy().astype(np.float64)  # (n, 2, NB, 7)
    cand = getattr(st, name).numpy().astype(np.float64)  # (n, 2, NC, 3)
    out = []
    k = g.contacts.shape[1] // 2
    active = {"right": (0,), "left": (1,)}.get(g.meta.get("hand_mode", "both"), (0, 1))
    for j, b in enumerate(idx):
        if src.has_contacts:
            c = g.contacts[b].reshape(2, k)
            if c.max() >= cand.shape[2]:
                raise BimanwarpError(f"{src.path}: grasp {b} has contact index {c.max()} >= {cand.shape[2]} candidates")
            pts = np.concatenate([cand[j, h, c[h]] for h in active])
            _, nrm = closest_points_on_mesh(pts, g.object_vertices, g.object_faces)
            pts = pts - radius[c[list(active)].ravel()][:, None] * nrm  # x = p - r n, as kernels/energy_terms.contact_sums
            side = np.repeat(active, k)
        else:
            pts, nrm, side = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int)
        out.append(PosedGrasp(body_tf=tf[j], contacts=pts, normals=-nrm, contact_side=side, active=active))
    return out


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def grasp_summary_markdown(src: GraspSource, index: int, shown: int | None = None, total_shown: int | None = None) -> str:
    """The side panel: energy terms (unweighted, with the weight) and validation numbers of one grasp."""
    from .energy import term_weights

    g = src.grasps
    w = term_weights(hand_mode=g.meta.get("hand_mode", "both"))  # the weights these grasps were optimized with
    pos = f" ({shown + 1} of {total_shown} shown)" if shown is not None else ""
    lines = [f"**{src.name}**, grasp **{index}** of {len(g)}{pos}", ""]
    if np.isfinite(g.energy[index]):
        lines += ["| term | value | weight |", "|---|---:|---:|", f"| **E total** | **{g.energy[index]:.4g}** | |"]
        lines += [f"| {k} | {v[index]:.4g} | {w.get(k, float('nan')):g} |" for k, v in g.terms.items()]
    else:
        lines.append("energy: not stored (recording)")
    lines.append("")
    res = src.results()
    v = src.validation
    if res is not None:
        lines += [f"validation: **{res[index]}**", ""]
    if "displacement" in v:
        d = np.atleast_2d(np.asarray(v["displacement"], dtype=np.float64))[index]
        lines += [f"object moved up to {_length(np.max(d))} (over {d.size} trials)", ""]
    if "pen_total" in v:
        pen = {k: float(np.asarray(v[f"pen_{k}"])[index]) for k in ("total", "hand_object", "inter_hand", "self") if f"pen_{k}" in v}
        lines += ["penetration " + ", ".join(f"{k.replace('_', '-')} {_length(x)}" for k, x in pen.items()), ""]
    if res is None and "displacement" not in v:
        lines.append("not validated")
    return "\n".join(lines)


def _length(x: float) -> str:
    return f"{x:.2f} m" if abs(x) >= 1 else f"{1e3 * x:.1f} mm"


# ----------------------------------------------------------------------------- the viewer
class GraspViewer:
    """A viser server showing one grasp of a :class:`Sources` at a time.

    Scene nodes: ``/object`` (mesh), ``/hands/<side>/<body>`` (one frame per link, posed per
    grasp) with the visual meshes ``/hands/<side>/<body>/<visual>`` below, ``/contacts/points``
    and ``/contacts/normals``; in recording playback also ``/load`` (the trial's load direction).
    """

    def __init__(self, sources: Sources, host: str = VIEW.host, port: int = VIEW.port, cfg: ViewConfig = VIEW, look: SceneLook = LOOK):
        try:
            import viser
        except ImportError as e:  # pragma: no cover - a dependency
            raise BimanwarpError("the viewer needs viser (pip install viser)") from e
        from .hand import HandPair

        self.sources, self.cfg, self.look = sources, cfg, look
        self.hands = HandPair(device=host_device())
        self._lock = threading.RLock()
        self._stop = threading.Event()
        try:
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        except OSError as e:
            raise BimanwarpError(f"cannot serve on {host}:{port} ({e})") from None
        self.host, self.port = host, int(self.server.get_port())
        try:
            self._build_scene(sources)
        except BaseException:
            self.close()  # never leave a server thread behind
            raise

    def _build_scene(self, sources: Sources) -> None:
        from .hand import SIDES, visual_meshes

        look = self.look
        sc = self.server.scene
        sc.set_up_direction("+z")
        self.links: list[list] = []
        for h, side in enumerate(SIDES):
            spec = self.hands.hands[h].spec
            frames = [sc.add_frame(f"/hands/{side}/{body}", show_axes=False) for body in spec.body_names]
            for vm in visual_meshes(spec):
                sc.add_mesh_simple(f"/hands/{side}/{spec.body_names[vm.body]}/{vm.name}", vm.vertices.astype(np.float32), vm.faces,
                                   color=look.hand_colors[h], position=tuple(vm.pos), wxyz=tuple(vm.quat))
            self.links.append(frames)
        self.source: GraspSource | None = None
        self.shown = np.zeros(0, int)  # grasp indices passing the filter
        self.cursor = 0
        self.index = 0
        self.displayed = -1  # the grasp whose scene update has finished (set last: GUI callbacks run on viser's threads)
        self.playing_recording = False
        self._object_key = None
        self._build_gui()
        self.set_source(sources.names[0])
        if sources.recording is not None and sources.recording.path == sources.path:
            self.set_recording_mode(True)  # given a recording alone: start in playback
        self._player = threading.Thread(target=self._play_loop, daemon=True)
        self._player.start()

    # -- URL / lifetime
    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def close(self) -> None:
        self._stop.set()
        self.server.stop()

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C)."""
        try:
            while not self._stop.is_set():
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    # -- GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        with gui.add_folder("Grasps"):
            self.gui_object = gui.add_dropdown("Object", tuple(self.sources.names), initial_value=self.sources.names[0],
                                               visible=len(self.sources.names) > 1)
            self.gui_filter = gui.add_dropdown("Filter", FILTERS, initial_value="all", hint="validation result (from `bimanwarp validate`)")
            self.gui_slider = gui.add_slider("Grasp", min=0, max=0, step=1, initial_value=0)
            self.gui_prev = gui.add_button("Prev", icon=None, hint="previous grasp (left arrow)")
            self.gui_next = gui.add_button("Next", icon=None, hint="next grasp (right arrow)")
            self.gui_contacts = gui.add_checkbox("Contacts and normals", initial_value=True)
            self.gui_info = gui.add_markdown("")
        self.gui_object.on_update(lambda _: self.set_source(self.gui_object.value))
        self.gui_filter.on_update(lambda _: self.set_filter(self.gui_filter.value))
        self.gui_slider.on_update(lambda _: self.show(int(self.gui_slider.value)))
        self.gui_prev.on_click(lambda _: self.step(-1))
        self.gui_next.on_click(lambda _: self.step(+1))
        self.gui_contacts.on_update(lambda _: self._draw_contacts())
        try:  # command palette hotkeys (viser >= 1.1): the arrow keys step too
            gui.add_command("Previous grasp", hotkey="arrowleft").on_trigger(lambda _: self.step(-1))
            gui.add_command("Next grasp", hotkey="arrowright").on_trigger(lambda _: self.step(+1))
        except (AttributeError, TypeError, ValueError):  # pragma: no cover - older viser
            pass
        rec = self.sources.recording
        self.gui_rec = None
        if rec is not None:
            with gui.add_folder("Recording"):
                gui.add_markdown(f"lift test of grasp **{rec.grasp_index}** ({rec.object_name}), {len(rec.trial_names)} trials, "
                                 f"{rec.n_frames - 1} steps at {rec.fps:g}/s; moved " +
                                 ", ".join(f"{n} {_length(d)}" for n, d in zip(rec.trial_names, rec.displacement)))
                self.gui_rec = gui.add_checkbox("Show recording", initial_value=False)
                self.gui_trial = gui.add_dropdown("Trial", tuple(rec.trial_names), initial_value=rec.trial_names[0])
                self.gui_frame = gui.add_slider("Step", min=0, max=rec.n_frames - 1, step=1, initial_value=0)
                self.gui_play = gui.add_checkbox("Play", initial_value=False)
                self.gui_fps = gui.add_number("Steps per second", initial_value=float(self.cfg.playback_fps), min=1.0, max=240.0)
            self.gui_rec.on_update(lambda _: self.set_recording_mode(self.gui_rec.value))
            self.gui_trial.on_update(lambda _: self._draw_recording())
            self.gui_frame.on_update(lambda _: self._draw_recording())

    # -- state changes (all under the lock; GUI callbacks come from viser's thread pool)
    def set_source(self, name: str) -> None:
        with self._lock:
            self.source = self.sources.get(name)
            if self.gui_object.value != name:
                self.gui_object.value = name
            validated = self.source.results() is not None
            self.gui_filter.disabled = not validated
            f = self.gui_filter.value if validated else "all"
            self._apply_filter(f)

    def set_filter(self, result: str) -> None:
        with self._lock:
            self._apply_filter(result)

    def _apply_filter(self, result: str) -> None:
        self.shown = self.source.select(result)
        if self.gui_filter.value != result:
            self.gui_filter.value = result
        n = len(self.shown)
        self.gui_slider.max = max(n - 1, 0)
        self.gui_slider.disabled = n <= 1
        self.cursor = 0
        self._draw_object(self.source.grasps.object_vertices, self.source.grasps.object_faces, ("grasps", self.source.name))
        if n == 0:
            self._hide_hands(True)
            self.gui_info.content = f"**{self.source.name}**: no grasp with result **{result}**"
            self._draw_contacts()
            return
        self._hide_hands(False)
        self._show_cursor(0)

    def show(self, cursor: int) -> None:
        """Show the ``cursor``-th grasp of the filtered list."""
        with self._lock:
            if len(self.shown):
                self._show_cursor(int(np.clip(cursor, 0, len(self.shown) - 1)))

    def step(self, delta: int) -> None:
        """Next (+1) / previous (-1) grasp of the filtered list, wrapping around."""
        with self._lock:
            if len(self.shown):
                self._show_cursor((self.cursor + delta) % len(self.shown))

    def show_index(self, index: int) -> None:
        """Show grasp ``index`` (switching the filter to "all" if it hides it)."""
        with self._lock:
            if index not in self.shown:
                self._apply_filter("all")
            self._show_cursor(int(np.flatnonzero(self.shown == index)[0]))

    def _show_cursor(self, cursor: int) -> None:
        self.cursor = cursor
        self.index = int(self.shown[cursor])
        if self.gui_slider.value != cursor:
            self.gui_slider.value = cursor
        if self.gui_rec is not None and self.gui_rec.value:
            self.gui_rec.value = False
            self.playing_recording = False
            self._draw_object(self.source.grasps.object_vertices, self.source.grasps.object_faces, ("grasps", self.source.name))
        self._posed = pose_grasps(self.hands, self.source, [self.index])[0]
        self._pose_hands(self._posed.body_tf)
        self._draw_contacts()
        self.gui_info.content = grasp_summary_markdown(self.source, self.index, cursor, len(self.shown))
        self.displayed = self.index

    # -- drawing
    def _draw_object(self, v: np.ndarray, f: np.ndarray, key) -> None:
        if self._object_key == key:
            return
        self._object_key = key
        self.object_node = self.server.scene.add_mesh_simple("/object", np.asarray(v, np.float32), np.asarray(f, np.int32),
                                                             color=self.look.object_color, side="double")
        v = np.asarray(v, np.float64)
        lo, size = float(np.min(v[:, 2])), float(np.max(np.ptp(v, axis=0)))
        reach = size / 2 + 0.25  # the object and both hands around it
        self.server.scene.add_grid("/ground", width=4 * reach, height=4 * reach, cell_size=0.05, section_size=0.25,
                                   position=(0.0, 0.0, lo - 0.002))
        cam = self.server.initial_camera
        cam.look_at = (0.0, 0.0, 0.0)
        cam.up = (0.0, 0.0, 1.0)
        cam.position = tuple(1.6 * reach * np.array([0.75, -0.55, 0.45]))

    def _hide_hands(self, hidden: bool) -> None:
        for frames in self.links:
            for fr in frames:
                fr.visible = not hidden

    def _pose_hands(self, body_tf: np.ndarray) -> None:
        wxyz = quat_xyzw_to_wxyz(body_tf[..., 3:])
        with self.server.atomic():
            for h, frames in enumerate(self.links):
                for k, fr in enumerate(frames):
                    fr.position = body_tf[h, k, :3]
                    fr.wxyz = wxyz[h, k]

    def _draw_contacts(self) -> None:
        sc = self.server.scene
        posed = getattr(self, "_posed", None)
        on = bool(self.gui_contacts.value) and posed is not None and len(posed.contacts) > 0 and len(self.shown) > 0 \
            and not self.playing_recording
        if not on:
            for name in ("/contacts/points", "/contacts/normals"):
                h = sc._handle_from_node_name.get(name)  # noqa: SLF001 - viser keeps no public lookup
                if h is not None:
                    h.visible = False
            return
        lk = self.look
        sc.add_point_cloud("/contacts/points", posed.contacts.astype(np.float32), colors=lk.contact_color,
                           point_size=2 * lk.contact_radius, point_shape="circle")
        seg = np.stack([posed.contacts, posed.contacts + lk.normal_length * posed.normals], axis=1).astype(np.float32)
        sc.add_arrows("/contacts/normals", seg, colors=lk.normal_color, shaft_radius=0.0015, head_radius=0.004, head_length=0.01)

    # -- recording playback
    def set_recording_mode(self, on: bool) -> None:
        rec = self.sources.recording
        if rec is None:
            raise BimanwarpError("no recording loaded (view REC.usdc, or view GRASPS --recording REC.usdc)")
        with self._lock:
            self.playing_recording = bool(on)
            if self.gui_rec.value != bool(on):
                self.gui_rec.value = bool(on)
            if on:
                self._hide_hands(False)
                self._draw_recording()
            else:
                node = self.server.scene._handle_from_node_name.get("/load")  # noqa: SLF001
                if node is not None:
                    node.visible = False
                self.object_node.position, self.object_node.wxyz = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
                self._draw_object(self.source.grasps.object_vertices, self.source.grasps.object_faces, ("grasps", self.source.name))
                if len(self.shown):
                    self._show_cursor(self.cursor)
            self._draw_contacts()

    def show_frame(self, trial: int, frame: int) -> None:
        """Recording playback: show control step ``frame`` of trial ``trial``."""
        rec = self.sources.recording
        with self._lock:
            if not self.playing_recording:
                self.set_recording_mode(True)
            self.gui_trial.value = rec.trial_names[int(trial)]
            self.gui_frame.value = int(np.clip(frame, 0, rec.n_frames - 1))
            self._draw_recording()

    def _draw_recording(self) -> None:
        rec = self.sources.recording
        with self._lock:
            if rec is None or not self.playing_recording:
                return
            k, f = rec.trial_names.index(self.gui_trial.value), int(self.gui_frame.value)
            self._draw_object(rec.object_vertices, rec.object_faces, ("recording", str(rec.path)))
            o = rec.object_tf[f, k]
            with self.server.atomic():
                self.object_node.position = o[:3]
                self.object_node.wxyz = quat_xyzw_to_wxyz(o[3:])
            self._pose_hands(rec.body_tf[f, k])
            d = rec.directions[k]
            top = np.array([0.0, 0.0, float(np.max(rec.object_vertices[:, 2])) + 0.05])
            self.server.scene.add_arrows("/load", np.array([[top, top + 0.1 * d]], np.float32), colors=self.look.load_color,
                                         shaft_radius=0.004, head_radius=0.01, head_length=0.025)
            moved = np.linalg.norm(rec.object_tf[f, k, :3] - rec.object_tf[0, k, :3])
            self.gui_info.content = (f"**recording** of grasp **{rec.grasp_index}** ({rec.object_name}), trial **{rec.trial_names[k]}**, "
                                     f"step {f} / {rec.n_frames - 1}: object moved {_length(moved)} "
                                     f"(final {_length(rec.displacement[k])})")

    def _play_loop(self) -> None:
        while not self._stop.is_set():
            rec = self.sources.recording
            if rec is not None and self.playing_recording and self.gui_play.value:
                with self._lock:
                    self.gui_frame.value = (int(self.gui_frame.value) + 1) % rec.n_frames
                    self._draw_recording()
                time.sleep(1.0 / max(float(self.gui_fps.value), 1.0))
            else:
                time.sleep(0.05)

    # -- introspection (tests)
    def node(self, name: str):
        """The server-side scene node ``name`` (None if absent)."""
        return self.server.scene._handle_from_node_name.get(name)  # noqa: SLF001

    def node_names(self) -> list[str]:
        return sorted(self.server.scene._handle_from_node_name)  # noqa: SLF001


def check_host(host: str) -> None:
    """``host`` names an address of this machine that a server can bind (viser retries a bad one
    without end): BimanwarpError otherwise."""
    import socket

    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        raise BimanwarpError(f"--host {host}: not an address or a host name this machine resolves ({e})") from None
    errors = []
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as sock:
                sock.bind(addr)
            return
        except OSError as e:
            errors.append(e.strerror or str(e))
    raise BimanwarpError(f"--host {host}: cannot serve there ({'; '.join(dict.fromkeys(errors))}): give an address of this machine, "
                         "e.g. 127.0.0.1 (this machine only) or 0.0.0.0 (every interface)")


def serve(path: str | Path, host: str = VIEW.host, port: int = VIEW.port, recording: str | Path | None = None,
          result: str = "all") -> GraspViewer:
    """Load ``path`` (and an optional recording) and start the viewer (returns at once; ``.wait()`` blocks)."""
    if not 0 <= int(port) <= 65535:
        raise BimanwarpError(f"--port must be in [0, 65535], got {port}")
    check_host(host)
    sources = Sources(path)
    if recording is not None:
        sources.attach_recording(recording)
    sources.get().select(result)  # a bad filter fails before the server starts
    viewer = GraspViewer(sources, host=host, port=port)
    if result != "all":
        try:
            viewer.set_filter(result)
        except BaseException:
            viewer.close()
            raise
    return viewer


__all__ = ["FILTERS", "GraspSource", "GraspViewer", "PosedGrasp", "Sources", "closest_points_on_mesh", "load_grasp_file",
           "pose_grasps", "serve"]
