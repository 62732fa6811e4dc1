"""The dataset pipeline: synthesize (and validate) grasps object by object into resumable shards.

Layout of a dataset folder ``OUT``::

    OUT/manifest.json          what is finished (written atomically after every object)
    OUT/shards/<name>.npz      one shard per object (written atomically)

**Shard** (``bimanwarp.shard/1``): a :class:`~bimanwarp.grasps.GraspSet` ``.npz`` (so
``GraspSet.load_npz`` reads it; keys in :mod:`bimanwarp.grasps`) plus

* ``shard_format`` -- ``"bimanwarp.shard/1"``; ``config_hash``, ``object_content_hash`` (hex strings);
* ``object_diameter`` (float64, m), ``object_source`` (string);
* ``clean`` -- (B,) bool, the energy thresholds of :func:`bimanwarp.optimize.clean_mask` (on the
  terms as optimized, see :class:`bimanwarp.config.Thresholds`);
* ``valid_<key>`` -- each per-grasp array the validator returned (``valid_success`` etc.);
  ``validation_keys`` -- a JSON list of those keys (empty without a validator).

Shards are written with fixed zip timestamps, so the same grasps give byte-identical shards.

**Manifest** (``bimanwarp.dataset/1``, JSON)::

    {"format": "bimanwarp.dataset/1", "bimanwarp": version, "updated": ISO time,
     "configs": {config_hash: run config},            # every config a shard was made with
     "objects": {name: {"name", "source", "content_hash", "config_hash", "shard": "shards/<name>.npz",
                        "shard_sha256", "requested", "grasps", "dropped_nonfinite", "clean",
                        "validated", "success", "seed", "seconds", "synth_seconds", "validate_seconds", "device",
                        "diameter", "scale", "density", "friction"[, "worker" (Ray runs: host and GPU)]}},
     "failed": {name: {"name", "source", "error", "config_hash"}}}   # objects that raised, retried next run

**Resume.** A run skips an object when its manifest entry exists, its config hash and the
object's content hash (:func:`bimanwarp.library.object_hash`) are unchanged, and the shard's
SHA-256 matches the entry; anything else (no entry, a truncated or overwritten shard, a changed
object or config) is redone, replacing the shard. Temp files of interrupted writes are never
read. Each object's seed is derived from ``(seed, name)`` (:func:`object_seed`), so the grasps
of an object do not depend on which other objects are in the run, or their order.

**Ray** (``run_dataset(..., ray_address=...)``): the driver does the resume check, hands each
pending object to an idle Ray actor (one per GPU, or ``ray_workers`` CPU workers), and as each
result arrives (``ray.wait``) writes the shard and then the manifest itself, exactly as a serial
run does; workers only compute, so they need no shared file system, and an interrupted Ray run
resumes like a serial one (a shard whose result never arrived has no entry and is redone).

**Config hash**: SHA-256 of the canonical JSON of the run config (:func:`run_config`):
grasps per object, batch size, MALA steps, seed, the full :class:`~bimanwarp.config.Config`
and the validator's identity (its ``protocol`` attribute if it has one, else its qualified
name). The device is not part of it (it is recorded per object).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import tarfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .config import DATASET, DEFAULT, Config, DatasetConfig, hashed_config
from .device import host_device
from .errors import NPZ_READ_ERRORS, BimanwarpError, ObjectError, SceneError
from .library import ObjectEntry, atomic_write_bytes, list_objects, npz_bytes, object_hash, safe_name, sha256_file

MANIFEST = "manifest.json"
SHARDS = "shards"
MANIFEST_FORMAT = "bimanwarp.dataset/1"
SHARD_FORMAT = "bimanwarp.shard/1"

ValidateFn = Callable[[Any, Any], dict]  # (ObjectModel, GraspSet) -> {key: (B, ...) array}


# ----------------------------------------------------------------------------- seeds, config
def _derive(*parts) -> int:
    return int.from_bytes(hashlib.sha256(":".join(map(str, ("bimanwarp.dataset", *parts))).encode()).digest()[:8], "little") % (2**30)


def object_seed(seed: int, name: str) -> int:
    """The seed of object ``name`` in a run seeded ``seed`` (independent of order and of the other objects)."""
    return _derive(int(seed), name)


def batch_seeds(seed: int, name: str, grasps: int, batch_size: int | None) -> list[tuple[int, int]]:
    """(batch, seed) per MALA batch of an object: batches of ``batch_size`` (the last one smaller)."""
    bs = grasps if not batch_size else min(int(batch_size), grasps)
    sizes = [bs] * (grasps // bs) + ([grasps % bs] if grasps % bs else [])
    base = object_seed(seed, name)
    return [(b, base if i == 0 else _derive(int(seed), name, i)) for i, b in enumerate(sizes)]


def _validator_id(validate_fn) -> Any:
    if validate_fn is None:
        return None
    proto = getattr(validate_fn, "protocol", None)
    if proto is not None:
        return json.loads(json.dumps(proto, sort_keys=True, default=str))
    return f"{getattr(validate_fn, '__module__', '?')}.{getattr(validate_fn, '__qualname__', type(validate_fn).__name__)}"


def run_config(grasps_per_object: int, steps: int | None, seed: int, batch_size: int | None = None, cfg: Config = DEFAULT,
               validate_fn: ValidateFn | None = None) -> dict:
    """The JSON-able description of a run whose hash decides whether a shard can be reused."""
    steps = cfg.mala.steps if steps is None else int(steps)
    bs = None if not batch_size or int(batch_size) >= grasps_per_object else int(batch_size)
    return {"format": SHARD_FORMAT, "grasps_per_object": int(grasps_per_object), "batch_size": bs, "steps": steps,
            "seed": int(seed), "config": json.loads(json.dumps(hashed_config(cfg))), "validation": _validator_id(validate_fn)}


def config_hash(run_cfg: dict) -> str:
    return hashlib.sha256(json.dumps(run_cfg, sort_keys=True).encode()).hexdigest()


# ----------------------------------------------------------------------------- shards
@dataclass
class Shard:
    """A shard as read back: the grasps, the validator's arrays and the bookkeeping fields."""

    grasps: Any  # GraspSet
    clean: np.ndarray
    validation: dict[str, np.ndarray]
    diameter: float
    content_hash: str
    config_hash: str
    source: str

    @property
    def name(self) -> str:
        return self.grasps.object_name

    @property
    def success(self) -> np.ndarray:
        """(G,) bool: the validator's success per grasp; all False for a shard made without validation."""
        ok = self.validation.get("success")
        return np.zeros(len(self.grasps.pose), bool) if ok is None else np.asarray(ok, bool)


def shard_arrays(grasps, clean: np.ndarray, validation: dict[str, np.ndarray], diameter: float, content_hash: str,
                 cfg_hash: str, source: str) -> dict[str, np.ndarray]:
    """The arrays of a shard file (see the module doc): the GraspSet's own, then the shard's."""
    data = grasps.arrays()
    data.update(shard_format=np.str_(SHARD_FORMAT), config_hash=np.str_(cfg_hash), object_content_hash=np.str_(content_hash),
                object_diameter=np.float64(diameter), object_source=np.str_(source), clean=np.asarray(clean, dtype=bool),
                validation_keys=np.str_(json.dumps(list(validation))))
    data.update({f"valid_{k}": np.asarray(v) for k, v in validation.items()})
    return data


def load_shard(path: str | Path) -> Shard:
    """Read a shard (BimanwarpError if it is missing, unreadable or not a shard)."""
    from .grasps import GraspSet

    path = Path(path)
    g = GraspSet.load_npz(path)  # checks the GraspSet part
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["shard_format"]) != SHARD_FORMAT:
                raise BimanwarpError(f"{path}: not a {SHARD_FORMAT} shard")
            keys = json.loads(str(z["validation_keys"]))
            validation = {k: z[f"valid_{k}"] for k in keys}
            return Shard(grasps=g, clean=z["clean"].astype(bool), validation=validation, diameter=float(z["object_diameter"]),
                         content_hash=str(z["object_content_hash"]), config_hash=str(z["config_hash"]), source=str(z["object_source"]))
    except (*NPZ_READ_ERRORS, KeyError, json.JSONDecodeError) as e:
        raise BimanwarpError(f"{path}: not a readable shard ({type(e).__name__}: {e})") from None


def _check_validation(out: Any, n: int, name: str) -> dict[str, np.ndarray]:
    """A validator's output as ``{key: (n, ...) array}``: a dict, or an object with ``as_arrays()``
    (:class:`bimanwarp.validate.ValidationResult`); a ``valid_`` prefix of a key is dropped."""
    if hasattr(out, "as_arrays"):
        out = out.as_arrays()
    if not isinstance(out, dict):
        raise BimanwarpError(f"{name}: the validator must return a dict of per-grasp arrays, got {type(out).__name__}")
    res = {}
    for k, v in out.items():
        if not isinstance(k, str) or not k or not all(c.isalnum() or c == "_" for c in k):
            raise BimanwarpError(f"{name}: validator key {k!r} must be a non-empty identifier")
        key = k[len("valid_"):] if k.startswith("valid_") and len(k) > len("valid_") else k
        a = np.asarray(v)
        if a.ndim == 0 or len(a) != n or a.dtype.kind not in "biufU":
            raise BimanwarpError(f"{name}: validator output {k!r} must be a (B={n}, ...) array of bool, numbers or strings, got {a.dtype} {a.shape}")
        if key in res:
            raise BimanwarpError(f"{name}: validator output has {key!r} twice")
        res[key] = a
    return res


def lift_validator(cfg=None, device: str | None = None, object_density: bool = False) -> ValidateFn:
    """The Newton lift test + penetration check (:func:`bimanwarp.validate.validate`) as a
    ``validate_fn``; its ``protocol`` (the :class:`~bimanwarp.config.ValidationConfig`) enters the
    config hash. The validator module is imported on the first call only.

    ``object_density``: each object is lifted at its own density (``obj.density``: the run's
    ``density``, else a USD prim's ``physics:density`` / ``physics:mass``, else 2500 kg/m^3, the
    density its shard records) instead of ``cfg.lift.density`` -- what ``bimanwarp dataset`` does
    without ``--density``, as ``synth`` / ``validate`` do. Where the two are equal (every library or
    mesh-folder object unless a density is given, and then both are it) nothing changes, so it
    leaves the config hash alone."""
    from dataclasses import replace

    from .config import DEFAULT_VALIDATION

    cfg = DEFAULT_VALIDATION if cfg is None else cfg

    def validate_fn(obj, grasps):
        from .validate import validate

        c = cfg
        if object_density and float(obj.density) != c.lift.density:
            c = replace(c, lift=replace(c.lift, density=float(obj.density)))
        return validate(obj, grasps, cfg=c, device=device)

    validate_fn.protocol = {"validator": "bimanwarp.validate.validate", "config": json.loads(json.dumps(hashed_config(cfg), default=str))}
    return validate_fn


def _concat(parts: list, meta: dict):
    from .grasps import GraspSet

    g0 = parts[0]
    return GraspSet(
        pose=np.concatenate([g.pose for g in parts]), contacts=np.concatenate([g.contacts for g in parts]),
        energy=np.concatenate([g.energy for g in parts]), terms={k: np.concatenate([g.terms[k] for g in parts]) for k in g0.terms},
        object_name=g0.object_name, object_vertices=g0.object_vertices, object_faces=g0.object_faces,
        object_density=g0.object_density, object_friction=g0.object_friction, object_scale=g0.object_scale, meta=meta)


def process_object(entry: ObjectEntry, out_dir: str | Path, run_cfg: dict, device: str | None = None,
                   validate_fn: ValidateFn | None = None, hands=None, cfg: Config = DEFAULT, obj=None,
                   success_key: str = DATASET.success_key) -> dict:
    """Synthesize (and validate) one object, write its shard atomically, return its manifest entry.

    The worker of the serial :func:`run_dataset` (only the caller writes the manifest). ``obj`` is
    the loaded object if the caller has it already. The Ray workers call :func:`make_shard`
    instead and leave the write to the driver.
    """
    data, rec = make_shard(entry, run_cfg, device, validate_fn, hands, cfg, obj, success_key)
    atomic_write_bytes(Path(out_dir) / rec["shard"], data)
    return rec


def make_shard(entry: ObjectEntry, run_cfg: dict, device: str | None = None, validate_fn: ValidateFn | None = None,
               hands=None, cfg: Config = DEFAULT, obj=None, success_key: str = DATASET.success_key) -> tuple[bytes, dict]:
    """Synthesize (and validate) one object: ``(shard file bytes, manifest entry)``, nothing written."""
    from .optimize import clean_mask, synthesize

    t0 = time.perf_counter()
    obj = obj if obj is not None else entry.load()
    if hands is None:
        from .hand import HandPair

        hands = HandPair(device=device)
    N, steps, seed = run_cfg["grasps_per_object"], run_cfg["steps"], run_cfg["seed"]
    parts, chunks = [], []
    for b, s in batch_seeds(seed, entry.name, N, run_cfg["batch_size"]):
        g = synthesize(obj, b, steps, seed=s, device=hands.device, cfg=cfg, hands=hands)
        parts.append(g)
        chunks.append({"batch": b, "seed": s, "dropped_nonfinite": g.meta.get("dropped_nonfinite", 0),
                       "rejected_nonfinite": g.meta.get("rejected_nonfinite", 0)})
    cfg_hash = config_hash(run_cfg)
    meta = dict(parts[0].meta)
    meta.update(seed=chunks[0]["seed"], batch=N, dropped_nonfinite=sum(c["dropped_nonfinite"] for c in chunks),
                rejected_nonfinite=sum(c["rejected_nonfinite"] for c in chunks),
                dataset={"seed": seed, "object_seed": object_seed(seed, entry.name), "batches": chunks, "config_hash": cfg_hash})
    grasps = _concat(parts, meta)
    t_synth = time.perf_counter()
    validation = {}
    if validate_fn is not None and len(grasps):
        validation = _check_validation(validate_fn(obj, grasps), len(grasps), entry.name)
    t_valid = time.perf_counter()
    clean = clean_mask(grasps.terms, cfg.thresholds) if len(grasps) else np.zeros(0, bool)
    content = object_hash(obj)
    diameter = round(float(obj.diameter), 9)  # to the nanometre: 0.3, not the mesh's 0.30000000000000004
    data = npz_bytes(shard_arrays(grasps, clean, validation, diameter, content, cfg_hash, entry.source))
    rel = f"{SHARDS}/{entry.name}.npz"
    succ = validation.get(success_key)
    return data, {
        "name": entry.name, "source": entry.source, "content_hash": content, "config_hash": cfg_hash, "shard": rel,
        "shard_sha256": hashlib.sha256(data).hexdigest(), "requested": int(N), "grasps": len(grasps),
        "dropped_nonfinite": int(meta["dropped_nonfinite"]), "clean": int(clean.sum()),
        "validated": int(len(grasps)) if validate_fn is not None else 0,
        "success": int(np.asarray(succ, bool).sum()) if succ is not None else None,
        "seed": object_seed(seed, entry.name), "seconds": round(time.perf_counter() - t0, 3), "device": str(hands.device),
        # load + synthesis, and validation (model build + simulation + penetration check), apart
        "synth_seconds": round(t_synth - t0, 3), "validate_seconds": round(t_valid - t_synth, 3),
        "diameter": diameter, "scale": float(obj.scale), "density": float(obj.density), "friction": float(obj.friction),
    }


# ----------------------------------------------------------------------------- manifest
def _empty_manifest() -> dict:
    from . import __version__

    return {"format": MANIFEST_FORMAT, "bimanwarp": __version__, "configs": {}, "objects": {}, "failed": {}}


LOCK = ".lock"


@contextlib.contextmanager
def dataset_lock(out_dir: str | Path):
    """Hold ``<out_dir>/.lock`` (``fcntl.flock``) while a run or a merge writes the folder: a second
    writer of the same folder would rewrite the manifest from its own copy and drop the other's
    objects. Raises BimanwarpError naming the holder; released when the writer ends or dies.
    Without ``fcntl`` (Windows) the folder is not guarded."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BimanwarpError(f"{out}: exists and is not a folder; choose another output folder")
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on Linux/macOS
        yield
        return
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    f = open(out / LOCK, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        raise BimanwarpError(f"{out}: {holder} is writing this dataset; give each process its own --out "
                             "and join the folders with `bimanwarp dataset merge`") from None
    try:
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        f.flush()
        yield
    finally:
        if created and [p.name for p in out.iterdir()] == [LOCK]:  # nothing written (a refused run): no folder left behind
            (out / LOCK).unlink()
            out.rmdir()
        f.close()


def _holds_lock(fn):
    """Run ``fn`` (an ``out_dir`` argument) inside :func:`dataset_lock` of that folder."""
    import functools
    import inspect

    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def locked(*args, **kwargs):
        bound = sig.bind(*args, **kwargs)
        bound.apply_defaults()  # out_dir left at its default is still the folder written
        with dataset_lock(bound.arguments["out_dir"]):
            return fn(*args, **kwargs)

    return locked


def _check_entries(path: Path, m: dict) -> None:
    """Every manifest entry names a file-safe object and its own shard, ``shards/<name>.npz``: a
    hand-edited or foreign manifest must not lead a merge or a read outside the folder."""
    for name, rec in m["objects"].items():
        if not isinstance(rec, dict) or safe_name(name) != name or rec.get("shard") != f"{SHARDS}/{name}.npz":
            raise BimanwarpError(f"{path}: manifest entry {name!r} is not a dataset object (name not file-safe, "
                                 f"or its shard not {SHARDS}/<name>.npz)")
    for name in m["failed"]:
        if safe_name(name) != name:
            raise BimanwarpError(f"{path}: failed entry {name!r} is not a file-safe object name")


def read_manifest(out_dir: str | Path, repair: bool = False) -> dict:
    """The manifest of a dataset folder (an empty one if there is none).

    A ``manifest.json`` that is not JSON (a damaged disk: it is only ever replaced atomically)
    raises BimanwarpError, or with ``repair`` (what :func:`run_dataset` does) is moved aside to
    ``manifest.json.corrupt-<time>`` with a warning, so that every shard is redone. JSON that is
    not a bimanwarp manifest always raises (the folder holds something else)."""
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        return _empty_manifest()
    try:
        m = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        if not repair:
            raise BimanwarpError(f"{path}: unreadable manifest ({e}); rerun the dataset command to rebuild it") from None
        aside = path.with_name(f"{MANIFEST}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}")
        os.replace(path, aside)
        import warnings

        warnings.warn(f"{path}: unreadable manifest ({e}); moved to {aside.name}, every shard will be redone", stacklevel=2)
        return _empty_manifest()
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT or not isinstance(m.get("objects"), dict):
        raise BimanwarpError(f"{path}: not a bimanwarp dataset manifest ({MANIFEST_FORMAT}); choose another output folder")
    m.setdefault("configs", {})
    m.setdefault("failed", {})
    _check_entries(path, m)
    return m


def write_manifest(out_dir: str | Path, manifest: dict) -> Path:
    from . import __version__

    manifest["bimanwarp"] = __version__
    manifest["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return atomic_write_bytes(Path(out_dir) / MANIFEST, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())


def shard_problem(out_dir: str | Path, entry: dict | None, cfg_hash: str | None = None, content_hash: str | None = None) -> str | None:
    """Why the shard of a manifest entry cannot be reused (None: it can)."""
    if entry is None:
        return "no manifest entry"
    if cfg_hash is not None and entry.get("config_hash") != cfg_hash:
        return "config changed"
    if content_hash is not None and entry.get("content_hash") != content_hash:
        return "object changed"
    path = Path(out_dir) / entry.get("shard", f"{SHARDS}/{entry.get('name')}.npz")
    if not path.is_file():
        return "shard missing"
    if sha256_file(path) != entry.get("shard_sha256"):
        return "shard corrupt (sha256 mismatch)"
    return None


def shard_replaced(out_dir: str | Path, entry: dict) -> bool:
    """The shard of a manifest entry is on disk but is not the one the manifest recorded (sha256
    mismatch: changed or replaced since it was written). A missing shard is not (its reader names
    it), nor one of an entry recording no sha256 (written by hand: read as it is)."""
    path = Path(out_dir) / entry["shard"]
    return path.is_file() and bool(entry.get("shard_sha256")) and shard_problem(out_dir, entry) is not None


def existing_manifest(out_dir: str | Path, label: object = None) -> dict:
    """The manifest of a folder that must already be a dataset (BimanwarpError naming ``label``, default the folder)."""
    out = Path(out_dir)
    if not (out / MANIFEST).is_file():
        raise BimanwarpError(f"{label if label is not None else out}: not a dataset folder (no {MANIFEST}: not a `bimanwarp dataset "
                             "--out` folder, or none of its objects finished)")
    return read_manifest(out)


def bad_shards(out_dir: str | Path, manifest: dict) -> str:
    """``"name (problem), ..."`` for every manifest entry whose shard cannot be used ("" when all can)."""
    bad = {n: p for n, p in ((n, shard_problem(out_dir, r)) for n, r in manifest["objects"].items()) if p}
    return ", ".join(f"{n} ({p})" for n, p in sorted(bad.items()))


def _remove_stale_temps(shard_dir: Path) -> None:
    """Delete temp files of writers on this host that are no longer running."""
    if not shard_dir.is_dir():
        return
    host = socket.gethostname()
    for p in shard_dir.glob(".*.tmp-*"):
        try:  # .<file>.tmp-<host>-<pid>-<random> (atomic_write_bytes)
            h, pid_s, _ = p.name.split(".tmp-", 1)[1].rsplit("-", 2)
            pid = int(pid_s)
        except ValueError:
            continue
        if h != host:
            continue  # another machine's writer (shared file system): leave it alone
        try:
            os.kill(pid, 0)
            alive = pid != os.getpid()  # our own leftovers are stale: this process writes nothing now
        except ProcessLookupError:
            alive = False
        except PermissionError:
            alive = True
        if not alive:
            try:
                p.unlink()
            except OSError:
                pass


# ----------------------------------------------------------------------------- progress
@dataclass
class DatasetProgress:
    """What a ``progress`` callback of :func:`run_dataset` receives (after each object, and once at the start)."""

    event: str  #: "start", "skipped", "done" or "failed"
    name: str | None  #: the object of this event
    objects_done: int  #: finished objects of this run's list (skipped included)
    objects_total: int
    objects_skipped: int
    objects_failed: int
    grasps_done: int  #: grasps in the finished shards (skipped included)
    grasps_new: int  #: grasps synthesized by this run
    grasps_per_s: float  #: grasps_new / seconds this run spent synthesizing
    clean_rate: float | None  #: fraction of finished grasps below the energy thresholds
    success_rate: float | None  #: fraction of validated grasps that succeeded (None without validation)
    elapsed: float  #: seconds since the run started
    reason: str | None = None  #: why an object was redone (or the error of a failed one)


def format_progress(p: DatasetProgress) -> str:
    """One line: ``12/100 objects (3 skipped) | 6144 grasps | 512.0 grasps/s | clean 41.2% | success 38.0%``."""
    s = f"{p.objects_done}/{p.objects_total} objects"
    if p.objects_skipped or p.objects_failed:
        s += f" ({p.objects_skipped} skipped" + (f", {p.objects_failed} failed" if p.objects_failed else "") + ")"
    s += f" | {p.grasps_done} grasps | {p.grasps_per_s:.1f} grasps/s"
    if p.clean_rate is not None:
        s += f" | clean {100 * p.clean_rate:.1f}%"
    if p.success_rate is not None:
        s += f" | success {100 * p.success_rate:.1f}%"
    return s


class RichProgress:
    """A rich progress bar as a ``progress`` callback: ``with RichProgress() as cb: run_dataset(..., progress=cb)``."""

    def __init__(self, console=None):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._p = Progress(TextColumn("[bold]dataset"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                           TextColumn("{task.fields[info]}"), console=console)
        self._task = None

    def __enter__(self):
        self._p.__enter__()
        return self

    def __exit__(self, *exc):
        return self._p.__exit__(*exc)

    def __call__(self, p: DatasetProgress) -> None:
        if self._task is None:
            self._task = self._p.add_task("dataset", total=p.objects_total, info="")
        info = format_progress(p).split(" | ", 1)[-1] + (f" | {p.name}" if p.name else "")
        self._p.update(self._task, completed=p.objects_done, info=info)
        if p.event in ("done", "failed") and not self._p.console.is_terminal:  # a log file gets one line per object
            self._p.console.print(f"{p.event} {p.name} ({p.elapsed:.0f} s): {format_progress(p)}", soft_wrap=True)


# ----------------------------------------------------------------------------- the run
@dataclass
class DatasetSummary:
    out_dir: Path
    names: list[str]
    done: list[str] = field(default_factory=list)  #: synthesized by this run
    skipped: list[str] = field(default_factory=list)  #: finished before, reused
    redone: dict[str, str] = field(default_factory=dict)  #: name -> why an existing entry or shard was not reused
    failed: dict[str, str] = field(default_factory=dict)  #: name -> error
    grasps: int = 0  #: grasps in the shards of ``names``
    seconds: float = 0.0
    success_rate: float | None = None
    clean_rate: float | None = None


def _entries(objects_source, diameter, density, friction) -> list[ObjectEntry]:
    from .objects import ObjectModel

    if isinstance(objects_source, (list, tuple)) and objects_source and all(isinstance(o, (ObjectModel, ObjectEntry)) for o in objects_source):
        out = []
        for o in objects_source:
            out.append(o if isinstance(o, ObjectEntry) else _ModelEntry(o.name, "model", o.source or o.name, model=o))
        names = [e.name for e in out]
        if len(set(names)) != len(names):
            raise BimanwarpError("run_dataset: object names must be unique")
        bad = [n for n in names if safe_name(n) != n]
        if bad:  # a name is a shard's file name
            raise BimanwarpError(f"run_dataset: object names must be file-safe (letters, digits, _ . -), got {bad[0]!r} (try library.safe_name)")
        return out
    return list_objects(objects_source, diameter=diameter, density=density, friction=friction)


@dataclass(frozen=True)
class _ModelEntry(ObjectEntry):
    model: Any = None

    def load(self, cache: bool = True, cfg=None):
        return self.model


def select_part(entries: list, part: str | tuple[int, int] | None) -> list:
    """Every N-th entry from the K-th for ``part`` ``"K/N"`` or ``(K, N)``, 0 <= K < N (None: all)."""
    if part is None:
        return list(entries)
    try:
        k, n = (int(x) for x in (part.split("/") if isinstance(part, str) else part))
    except (ValueError, TypeError):
        raise BimanwarpError(f"part {part!r}: expected K/N, e.g. 0/3") from None
    if not 0 <= k < n:
        raise BimanwarpError(f"part {part!r}: need 0 <= K < N")
    return list(entries)[k::n]


@_holds_lock
def run_dataset(objects_source, grasps_per_object: int = DATASET.grasps_per_object, out_dir: str | Path = "dataset",
                steps: int | None = None, seed: int = 0, device: str | None = None, validate_fn: ValidateFn | None = None,
                batch_size: int | None = DATASET.batch_size, progress: Callable[[DatasetProgress], None] | None = None,
                cfg: Config = DEFAULT, diameter: float | None = None, density: float | None = None, friction: float | None = None,
                dcfg: DatasetConfig = DATASET, hands=None, ray_address: str | None = None,
                ray_workers: int | None = None, part: str | tuple[int, int] | None = None) -> DatasetSummary:
    """Synthesize ``grasps_per_object`` grasps per object of ``objects_source`` into ``out_dir``, resuming.

    ``objects_source``: anything :func:`bimanwarp.library.list_objects` takes (``"library[:N[:SEED]]"``,
    a folder of meshes, a mesh, a USD stage) or a list of ObjectModels. ``validate_fn(obj, grasps)``
    returns per-grasp arrays stored in the shard as ``valid_<key>``; its ``dcfg.success_key``
    (``"success"``) entry drives the success rate. ``progress(DatasetProgress)`` runs at the start
    and after every object. An object that raises :class:`~bimanwarp.errors.ObjectError` or
    :class:`~bimanwarp.errors.SceneError` (a bad mesh or prim) is recorded under ``"failed"`` and
    retried next run; other exceptions (a validator returning wrong shapes, an interrupt) propagate,
    and the manifest stays valid.

    ``ray_address`` (None: serial, in this process) distributes the objects over a Ray cluster
    (:func:`_run_ray`): ``"local"`` starts one on this machine, ``"auto"``, ``"HOST:PORT"`` or
    ``"ray://HOST:PORT"`` connect to a running one (an already initialized Ray is used as it is).
    One worker per GPU (``num_gpus=1``) when ``device`` is None and the cluster has GPUs or
    ``device`` is a CUDA device; else ``ray_workers`` (default: the cluster's CPUs) workers run
    Warp on ``"cpu"``. Shards are byte-identical to a serial run's and resume the same way.
    ``part`` ``"K/N"`` (or ``(K, N)``): only every N-th object of the list from the K-th
    (:func:`select_part`) -- N processes with K = 0..N-1 and their own ``out_dir`` share one
    machine or GPU, and ``merge`` joins their folders (each object's seed depends on its name
    alone, so the merged dataset equals a single run's).
    See the module doc for the folder layout and the resume rules.
    """
    if int(grasps_per_object) < 1:
        raise BimanwarpError(f"grasps per object must be at least 1, got {grasps_per_object}")
    if batch_size is not None and int(batch_size) < 1:
        raise BimanwarpError(f"batch size must be at least 1, got {batch_size}")
    if ray_workers is not None and int(ray_workers) < 1:
        raise BimanwarpError(f"ray workers must be at least 1, got {ray_workers}")
    t_start = time.perf_counter()
    out = Path(out_dir)
    entries = select_part(_entries(objects_source, diameter, density, friction), part)
    rcfg = run_config(int(grasps_per_object), steps, seed, batch_size, cfg, validate_fn)
    chash = config_hash(rcfg)
    manifest = read_manifest(out, repair=True)
    (out / SHARDS).mkdir(parents=True, exist_ok=True)
    manifest["configs"][chash] = rcfg
    _remove_stale_temps(out / SHARDS)
    _remove_stale_temps(out)  # an interrupted manifest write's temp
    summary = DatasetSummary(out_dir=out, names=[e.name for e in entries])
    stats = {"grasps": 0, "new": 0, "clean": 0, "validated": 0, "success": 0, "work": 0.0}

    def tally(rec: dict) -> None:
        stats["grasps"] += rec["grasps"]
        stats["clean"] += rec["clean"]
        if rec.get("success") is not None:
            stats["validated"] += rec["validated"]
            stats["success"] += rec["success"]

    def report(event: str, name: str | None, reason: str | None = None) -> None:
        if progress is None:
            return
        progress(DatasetProgress(
            event=event, name=name, objects_done=len(summary.done) + len(summary.skipped) + len(summary.failed),
            objects_total=len(entries), objects_skipped=len(summary.skipped), objects_failed=len(summary.failed),
            grasps_done=stats["grasps"], grasps_new=stats["new"], grasps_per_s=stats["new"] / stats["work"] if stats["work"] > 0 else 0.0,
            clean_rate=stats["clean"] / stats["grasps"] if stats["grasps"] else None,
            success_rate=stats["success"] / stats["validated"] if stats["validated"] else None,
            elapsed=time.perf_counter() - t_start, reason=reason))

    def failed(entry: ObjectEntry, err: str) -> None:
        # a finished shard of this object (an earlier run) stays: a run that fails (a bad option, a
        # broken file) must not erase what is done; only a new shard replaces it
        manifest["failed"][entry.name] = {"name": entry.name, "source": entry.source, "error": err, "config_hash": chash}
        write_manifest(out, manifest)
        summary.failed[entry.name] = err
        report("failed", entry.name, err)

    def finished(entry: ObjectEntry, rec: dict, work: float | None = None) -> None:
        """Record a shard that is on disk (the manifest is written after the shard, never before)."""
        manifest["objects"][entry.name] = rec
        manifest["failed"].pop(entry.name, None)
        write_manifest(out, manifest)
        summary.done.append(entry.name)
        stats["new"] += rec["grasps"]
        stats["work"] = stats["work"] + rec["seconds"] if work is None else work
        tally(rec)
        report("done", entry.name, summary.redone.get(entry.name))

    def pending():
        """The objects to (re)do, in order, after recording the skipped and unloadable ones."""
        for entry in entries:
            try:
                obj = entry.load()
            except (ObjectError, SceneError) as e:
                failed(entry, str(e))
                continue
            rec = manifest["objects"].get(entry.name)
            problem = shard_problem(out, rec, chash, object_hash(obj))
            if problem is None:
                summary.skipped.append(entry.name)
                manifest["failed"].pop(entry.name, None)
                tally(rec)
                report("skipped", entry.name)
                continue
            if rec is not None or (out / SHARDS / f"{entry.name}.npz").exists():
                summary.redone[entry.name] = problem
            yield entry, obj

    report("start", None)
    if ray_address is None:
        from .device import resolve_device
        from .hand import HandPair

        device = resolve_device(device)
        for entry, obj in pending():
            if hands is None:
                hands = HandPair(device=device)
            try:
                rec = process_object(entry, out, rcfg, device, validate_fn, hands, cfg, obj=obj, success_key=dcfg.success_key)
            except (ObjectError, SceneError) as e:
                failed(entry, str(e))
                continue
            finished(entry, rec)
    else:
        def write_and_record(entry: ObjectEntry, data: bytes, rec: dict, work: float) -> None:
            atomic_write_bytes(out / rec["shard"], data)
            finished(entry, rec, work)

        _run_ray(pending(), ray_address, ray_workers, device, rcfg, validate_fn, cfg, dcfg.success_key,
                 on_done=write_and_record, on_failed=failed)
        order = {n: i for i, n in enumerate(summary.names)}
        summary.done.sort(key=order.__getitem__)  # completion order -> the run's order
    write_manifest(out, manifest)
    summary.grasps = stats["grasps"]
    summary.seconds = time.perf_counter() - t_start
    summary.clean_rate = stats["clean"] / stats["grasps"] if stats["grasps"] else None
    summary.success_rate = stats["success"] / stats["validated"] if stats["validated"] else None
    return summary


# ----------------------------------------------------------------------------- Ray
class _ShardWorker:
    """A Ray actor (``ray.remote(_ShardWorker)``): one per GPU or CPU slot, with its own HandPair.

    It only computes (:func:`make_shard`) and returns the shard bytes and manifest entry; the
    driver writes both, so workers need no shared file system and never touch the manifest."""

    def __init__(self, device: str, validate_fn, cfg: Config, success_key: str):
        self.device, self.validate_fn, self.cfg, self.success_key = device, validate_fn, cfg, success_key
        self.hands = None

    def make(self, entry: ObjectEntry, obj, run_cfg: dict):
        if self.hands is None:
            from .device import quiet_warp, resolve_device
            from .hand import HandPair

            quiet_warp()  # as the CLI does for a serial run: no per-module load lines from every worker
            self.hands = HandPair(device=resolve_device(self.device))  # "cuda": the GPU Ray gave this worker
        try:
            data, rec = make_shard(entry, run_cfg, self.hands.device, self.validate_fn, self.hands, self.cfg, obj, self.success_key)
        except (ObjectError, SceneError) as e:
            return "failed", str(e)
        import ray

        gpus = ray.get_gpu_ids()
        rec["worker"] = socket.gethostname() + (f" gpu {','.join(map(str, gpus))}" if gpus else "")
        return "done", (data, rec)


def _run_ray(jobs: Iterable, address: str, workers: int | None, device: str | None, run_cfg: dict, validate_fn,
             cfg: Config, success_key: str, on_done: Callable, on_failed: Callable) -> None:
    """Run :func:`make_shard` for each ``(entry, obj)`` of ``jobs`` on Ray actors.

    Objects are handed to idle actors one at a time (so a slow object does not hold up a queue),
    results are taken as they arrive (``ray.wait``) and passed to ``on_done(entry, data, rec,
    seconds since the first dispatch)`` / ``on_failed(entry, error)`` in this process, which alone
    writes shards and manifest. On any exception (an interrupt, a worker error, a lost node) the
    actors are killed, so an interrupted run leaves what a serial one leaves."""
    try:
        import ray
    except ImportError:  # pragma: no cover - ray is a dependency
        raise BimanwarpError("--ray needs the ray package (pip install 'ray>=2.9')") from None
    import dataclasses
    import logging

    started = False
    if not ray.is_initialized():
        kw = {"include_dashboard": False} if address == "local" else {}
        ray.init(address=address, logging_level=logging.WARNING, **kw)
        started = True
    try:
        res = ray.cluster_resources()
        gpus = int(res.get("GPU", 0))
        use_gpu = gpus > 0 if device is None else str(device).startswith("cuda")
        if use_gpu and gpus == 0:
            raise BimanwarpError(f"device {device!r} requested but the Ray cluster has no GPUs")
        if not use_gpu and device not in (None, "cpu"):
            raise BimanwarpError(f"device {device!r}: a Ray run uses 'cuda' (one worker per GPU) or 'cpu'")
        n = int(workers) if workers else max(1, gpus if use_gpu else int(res.get("CPU", 1)))
        Worker = ray.remote(num_cpus=1, num_gpus=1 if use_gpu else 0, max_restarts=1, max_task_retries=1)(_ShardWorker)
        wdev = "cuda" if use_gpu else "cpu"
        actors, idle, inflight = [], [], {}
        jobs, exhausted, t0 = iter(jobs), False, None
        try:
            while True:
                while not exhausted and (idle or len(actors) < n):
                    job = next(jobs, None)  # loads the object and checks its shard (skips happen here)
                    if job is None:
                        exhausted = True
                        break
                    entry, obj = job
                    if not idle:
                        actors.append(Worker.remote(wdev, validate_fn, cfg, success_key))
                        idle.append(actors[-1])
                    actor = idle.pop()
                    obj = dataclasses.replace(obj, _meshes={})  # no device meshes over the wire
                    if isinstance(entry, _ModelEntry):
                        entry = dataclasses.replace(entry, model=None)  # the model travels once, as obj
                    inflight[actor.make.remote(entry, obj, run_cfg)] = (entry, actor)
                    t0 = time.perf_counter() if t0 is None else t0
                if not inflight:
                    break
                (ref,), _ = ray.wait(list(inflight), num_returns=1)
                entry, actor = inflight.pop(ref)
                status, payload = ray.get(ref)
                idle.append(actor)
                if status == "failed":
                    on_failed(entry, payload)
                else:
                    on_done(entry, *payload, time.perf_counter() - t0)
        finally:
            for a in actors:
                ray.kill(a)
    finally:
        if started:
            ray.shutdown()


# ----------------------------------------------------------------------------- reading, checking, moving
def verify_dataset(out_dir: str | Path, full: bool = True) -> dict[str, str | None]:
    """name -> problem (None when fine) for every manifest entry; ``full`` also reads each shard
    and checks its grasp count and hashes against the entry. Shards without an entry are
    reported as ``"no manifest entry"``."""
    out = Path(out_dir)
    m = read_manifest(out)
    res: dict[str, str | None] = {}
    for name, rec in m["objects"].items():
        prob = shard_problem(out, rec)
        if prob is None and full:
            try:
                sh = load_shard(out / rec["shard"])
                if len(sh.grasps) != rec["grasps"] or sh.config_hash != rec["config_hash"] or sh.content_hash != rec["content_hash"]:
                    prob = "shard does not match its manifest entry"
            except BimanwarpError as e:
                prob = str(e)
        res[name] = prob
    for p in sorted((out / SHARDS).glob("*.npz")):
        if p.stem not in m["objects"]:
            res[p.stem] = "no manifest entry"
    return res


def iter_shards(out_dir: str | Path, names: Iterable[str] | None = None):
    """Yield the :class:`Shard` of each finished object (manifest order, or ``names``). Every name
    is checked before the first shard is read: an unknown one raises (naming all of them and the
    finished objects) before any caller's work on the others. A shard that is not the one the
    manifest recorded (sha256) raises when its turn comes, rather than being read as that object's."""
    out = Path(out_dir)
    m = existing_manifest(out)
    names = list(names) if names is not None else sorted(m["objects"])
    missing = [n for n in names if n not in m["objects"]]
    if missing:
        raise BimanwarpError(f"{out}: no finished object {', '.join(map(repr, missing))} in the manifest "
                             f"(finished: {', '.join(sorted(m['objects'])) or 'none'})")
    for name in names:
        entry = m["objects"][name]
        path = out / entry["shard"]
        if shard_replaced(out, entry):  # a missing one: load_shard names it
            raise BimanwarpError(f"{path}: not the shard the manifest recorded for {name} (sha256 mismatch: changed or replaced "
                                 "since it was written); `bimanwarp dataset verify` lists every such shard, rerunning the dataset "
                                 "command redoes them")
        yield load_shard(path)


def pack(out_dir: str | Path, tar_path: str | Path) -> Path:
    """One archive of a dataset: ``<folder name>/manifest.json`` and every shard of the manifest,
    checked against its SHA-256 first (BimanwarpError naming the bad ones). ``.tar`` plain
    (shards are compressed already), ``.tar.gz``/``.tgz`` gzip, ``.tar.xz``/``.txz`` xz, ``.tar.bz2``; written atomically.
    Another suffix is refused."""
    out = Path(out_dir)
    m = existing_manifest(out)
    bad = bad_shards(out, m)
    if bad:
        raise BimanwarpError(f"{out}: cannot pack, bad shards: {bad} -- rerun the dataset command to redo them")
    tar_path = Path(tar_path)
    modes = {".tar": "w", ".tar.gz": "w:gz", ".tgz": "w:gz", ".tar.xz": "w:xz", ".txz": "w:xz", ".tar.bz2": "w:bz2"}
    mode = next((m for suf, m in modes.items() if tar_path.name.endswith(suf)), None)
    if mode is None:  # not a plain tar under another name
        raise BimanwarpError(f"{tar_path}: pack writes {', '.join(modes)} archives")
    top = out.resolve().name
    tar_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tar_path.with_name(f".{tar_path.name}.tmp-{socket.gethostname()}-{os.getpid()}")

    def clean(ti: tarfile.TarInfo) -> tarfile.TarInfo:
        ti.uid = ti.gid = 0
        ti.uname = ti.gname = ""
        return ti

    try:
        with tarfile.open(tmp, mode) as tf:
            tf.add(out / MANIFEST, arcname=f"{top}/{MANIFEST}", filter=clean)
            for name in sorted(m["objects"]):
                rel = m["objects"][name]["shard"]
                tf.add(out / rel, arcname=f"{top}/{rel}", filter=clean)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, tar_path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return tar_path


@dataclass
class MergeSummary:
    added: list[str] = field(default_factory=list)  #: objects copied into the destination
    same: list[str] = field(default_factory=list)  #: already there with the identical shard (a rerun)
    failed: list[str] = field(default_factory=list)  #: still failed: no source finished them


def _merge_source(src: Path, stack) -> Path:
    """A dataset folder, or a ``dataset pack`` archive (any tar compression) unpacked to a temp folder."""
    import tempfile

    if src.is_dir():
        return src
    if not (src.is_file() and tarfile.is_tarfile(src)):
        raise BimanwarpError(f"{src}: neither a dataset folder nor a tar archive of one")
    tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bimanwarp-merge-")))
    try:
        with tarfile.open(src, "r:*") as tf:
            if hasattr(tarfile, "data_filter"):
                tf.extractall(tmp, filter="data")  # refuses absolute paths, links out of the folder, devices
            else:  # Python < 3.10.12 / 3.11.4: only plain files and folders with relative, inward paths
                for ti in tf.getmembers():
                    if not (ti.isfile() or ti.isdir()) or Path(ti.name).is_absolute() or ".." in Path(ti.name).parts:
                        raise BimanwarpError(f"{src}: unsafe archive member {ti.name!r}")
                tf.extractall(tmp)
    except (tarfile.TarError, OSError, EOFError) as e:
        raise BimanwarpError(f"{src}: cannot unpack ({type(e).__name__}: {e})") from None
    tops = [d for d in tmp.iterdir() if (d / MANIFEST).is_file()]
    if len(tops) != 1:
        raise BimanwarpError(f"{src}: the archive holds {len(tops)} dataset folders, expected one (made by `dataset pack`)")
    return tops[0]


@_holds_lock
def merge(sources: Iterable[str | Path], out_dir: str | Path) -> MergeSummary:
    """Merge finished objects of several datasets (folders or ``dataset pack`` archives) into ``out_dir``.

    Every source shard is checked against its manifest SHA-256 first; nothing is written if one is
    bad. An object in two places must have byte-identical shards (a rerun of the same job):
    different shards for one name raise BimanwarpError naming both, since which to keep is the
    user's call. Shards are copied first (atomically), the manifest last, so an interrupted merge
    leaves the destination valid and a rerun completes it. ``out_dir`` may already be a dataset;
    its own objects stay. Objects that failed in a source stay in ``failed`` only if no source
    (nor the destination) finished them."""

    out = Path(out_dir)
    srcs = [Path(s) for s in sources]
    if not srcs:
        raise BimanwarpError("merge needs at least one source dataset")
    with contextlib.ExitStack() as stack:
        dirs = [_merge_source(s, stack) for s in srcs]
        manifests = []
        for s, d in zip(srcs, dirs):
            if d.resolve() == out.resolve():
                raise BimanwarpError(f"{s}: is the destination itself")
            manifests.append(existing_manifest(d, s))
        dest = read_manifest(out)
        bad = bad_shards(out, dest)
        if bad:
            raise BimanwarpError(f"{out}: bad shards in the destination: {bad}")
        origin = {n: out for n in dest["objects"]}
        plan: dict[str, tuple[Path, dict, dict]] = {}  # name -> source dir, entry, its config
        summary = MergeSummary()
        failed: dict[str, Any] = dict(dest["failed"])
        for s, d, m in zip(srcs, dirs, manifests):
            bad = bad_shards(d, m)
            if bad:
                raise BimanwarpError(f"{s}: bad shards: {bad} -- rerun its dataset command to redo them, then merge again")
            for name, rec in sorted(m["objects"].items()):
                have = dest["objects"].get(name) or (plan[name][1] if name in plan else None)
                if have is not None:
                    if have["shard_sha256"] != rec["shard_sha256"]:
                        where = origin.get(name, "?")
                        raise BimanwarpError(f"object {name!r} is in {where} and in {s} with different shards; "
                                             f"remove it from one of them (or merge into another folder) first")
                    summary.same.append(name)
                    continue
                cfg = m["configs"].get(rec["config_hash"])
                if cfg is None:
                    raise BimanwarpError(f"{s}: manifest entry {name!r} names config {rec['config_hash'][:12]}, which it does not hold")
                plan[name] = (d, rec, cfg)
                origin[name] = s
            for name, err in m["failed"].items():
                failed.setdefault(name, err)
        for name, (d, rec, cfg) in plan.items():
            data = (d / rec["shard"]).read_bytes()
            if hashlib.sha256(data).hexdigest() != rec["shard_sha256"]:  # changed since the check
                raise BimanwarpError(f"{d / rec['shard']}: changed while merging")
            atomic_write_bytes(out / SHARDS / f"{name}.npz", data)
            dest["configs"].setdefault(rec["config_hash"], cfg)
            dest["objects"][name] = dict(rec, shard=f"{SHARDS}/{name}.npz")
            summary.added.append(name)
        dest["failed"] = {n: e for n, e in failed.items() if n not in dest["objects"]}
        summary.failed = sorted(dest["failed"])
        write_manifest(out, dest)
    return summary


def export_usd(out_dir: str | Path, names: Iterable[str] | None = None, dest: str | Path | None = None, layout: str = "timeline",
               max_grasps: int | None = None, hands=None, suffix: str = ".usda") -> list[Path]:
    """Write ``<dest>/<name>.usda`` (default ``dest``: ``<out_dir>/usd``) per selected object with
    :func:`bimanwarp.usd.write_grasps` (at most ``max_grasps`` grasps each); the validator's arrays
    and ``clean`` are added to ``/World/grasps`` as ``bimanwarp:valid:<key>`` / ``bimanwarp:clean``."""
    from .hand import HandPair
    from .usd import write_grasp_arrays, write_grasps

    if max_grasps is not None and int(max_grasps) < 1:
        raise BimanwarpError(f"export: --max-grasps must be at least 1, got {max_grasps}")
    out = Path(out_dir)
    dest = Path(dest) if dest is not None else out / "usd"
    existing_manifest(out)  # a folder that is no dataset is refused, not exported as empty
    hands = hands or HandPair(device=host_device())
    written = []
    for sh in iter_shards(out, names):  # an unknown name is refused before the first file is written
        idx = slice(None) if max_grasps is None else slice(0, int(max_grasps))
        g = sh.grasps.select(idx)
        if len(g) == 0:
            continue
        path = write_grasps(dest / f"{sh.name}{suffix}", g, hands=hands, layout=layout)
        write_grasp_arrays(path, {"clean": sh.clean[idx], **{f"valid:{k}": np.asarray(v)[idx] for k, v in sh.validation.items()}})
        written.append(path)
    return written


__all__ = [
    "DatasetProgress", "DatasetSummary", "MANIFEST", "RichProgress", "SHARDS", "Shard", "batch_seeds", "config_hash", "select_part",
    "export_usd", "format_progress", "iter_shards", "lift_validator", "load_shard", "object_seed", "pack", "process_object", "read_manifest",
    "run_config", "run_dataset", "shard_problem", "verify_dataset", "write_manifest",
]
