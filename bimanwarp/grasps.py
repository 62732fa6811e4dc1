"""Grasp results as arrays: :class:`GraspSet`, saved as ``.npz`` (and as USD by :mod:`bimanwarp.usd`).

Layout of one grasp ``b`` (all arrays have the batch ``B`` first):

* ``pose[b]`` (62,) float32 -- ``[right, left]``, each ``t (3) | rot6d (6) | q (22)`` exactly as
  :meth:`bimanwarp.hand.HandPair.make_pose` (object frame, metres).
* ``contacts[b]`` (8,) int32 -- 4 right-hand then 4 left-hand contact points, each an index into
  that hand's ``HandSpec.contact_candidates`` (any even width ``2k`` is accepted: ``k`` per hand).
* ``energy[b]`` float32 -- total weighted energy; ``terms[name][b]`` float32 -- the unweighted
  energy terms, keys from :data:`ENERGY_TERMS` (a subset may be present).
* the object in its own frame (metres, centre of mass at 0): ``object_vertices`` (N, 3) float64,
  ``object_faces`` (M, 3) int32, ``object_density`` / ``object_friction`` / ``object_scale`` and
  ``object_name`` as in :class:`~bimanwarp.objects.ObjectModel`;
* ``meta``: a JSON object (seed, steps, device, config, bimanwarp version, ...), stored as a JSON
  string (normalized through JSON on construction, so tuples become lists).

``.npz`` keys: ``pose``, ``contacts``, ``energy``, ``term_<name>`` per term, ``object_vertices``,
``object_faces``, ``object_name``, ``object_density``, ``object_friction``, ``object_scale``, ``meta``
(JSON string) and ``format`` (``"bimanwarp.GraspSet/1"``); it loads without pickle.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import NPZ_READ_ERRORS, BimanwarpError

ENERGY_TERMS = ("fc", "dis", "objpen", "selfpen", "bimpen", "joint", "vew")
NPZ_FORMAT = "bimanwarp.GraspSet/1"
_ARRAY_FIELDS = ("pose", "contacts", "energy", "object_vertices", "object_faces")
_SCALAR_FIELDS = ("object_density", "object_friction", "object_scale")


def _pose_dim() -> int:
    from .assets import load_hand_spec

    return 2 * load_hand_spec().pose_dim


@dataclass(eq=False)
class GraspSet:
    """B bimanual grasps of one object (see the module doc for the array layout)."""

    pose: np.ndarray  # (B, 62) float32
    contacts: np.ndarray  # (B, 8) int32
    energy: np.ndarray  # (B,) float32
    terms: dict[str, np.ndarray]  # name -> (B,) float32, names from ENERGY_TERMS
    object_name: str
    object_vertices: np.ndarray  # (N, 3) float64
    object_faces: np.ndarray  # (M, 3) int32
    object_density: float
    object_friction: float
    object_scale: float
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        def arr(name: str, value, dtype, shape: tuple) -> np.ndarray:
            try:
                a = np.asarray(value)
                if np.issubdtype(np.dtype(dtype), np.integer) and a.size and not np.issubdtype(a.dtype, np.integer):
                    raise TypeError(f"{a.dtype} is not an integer type")
                a = np.ascontiguousarray(a, dtype=dtype)
            except (TypeError, ValueError) as e:
                raise BimanwarpError(f"GraspSet.{name}: cannot convert to {np.dtype(dtype)} ({e})") from None
            if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
                want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
                raise BimanwarpError(f"GraspSet.{name} must have shape {want}, got {a.shape}")
            return a

        self.pose = arr("pose", self.pose, np.float32, (None, _pose_dim()))
        B = len(self.pose)
        self.contacts = arr("contacts", self.contacts, np.int32, (B, None))
        if self.contacts.shape[1] == 0 or self.contacts.shape[1] % 2:
            raise BimanwarpError(f"GraspSet.contacts must have an even, non-zero width (k right then k left), got {self.contacts.shape}")
        if self.contacts.size and self.contacts.min() < 0:
            raise BimanwarpError("GraspSet.contacts: contact indices must be non-negative")
        self.energy = arr("energy", self.energy, np.float32, (B,))
        if not isinstance(self.terms, dict):
            raise BimanwarpError(f"GraspSet.terms must be a dict of name -> (B,) arrays, got {type(self.terms).__name__}")
        unknown = sorted(set(self.terms) - set(ENERGY_TERMS))
        if unknown:
            raise BimanwarpError(f"GraspSet.terms: unknown energy terms {unknown} (known: {', '.join(ENERGY_TERMS)})")
        self.terms = {k: arr(f"terms[{k!r}]", self.terms[k], np.float32, (B,)) for k in ENERGY_TERMS if k in self.terms}
        self.object_vertices = arr("object_vertices", self.object_vertices, np.float64, (None, 3))
        self.object_faces = arr("object_faces", self.object_faces, np.int32, (None, 3))
        nv = len(self.object_vertices)
        if self.object_faces.size and (self.object_faces.min() < 0 or self.object_faces.max() >= nv):
            raise BimanwarpError(f"GraspSet.object_faces: indices out of range [0, {nv})")
        self.object_name = str(self.object_name)
        for k in _SCALAR_FIELDS:
            try:
                setattr(self, k, float(getattr(self, k)))
            except (TypeError, ValueError):
                raise BimanwarpError(f"GraspSet.{k} must be a number, got {getattr(self, k)!r}") from None
        if not isinstance(self.meta, dict):
            raise BimanwarpError(f"GraspSet.meta must be a dict, got {type(self.meta).__name__}")
        self.meta = json.loads(self.meta_json())

    # -- construction
    @classmethod
    def from_object(cls, obj, pose, contacts, energy, terms: dict[str, np.ndarray], meta: dict | None = None) -> "GraspSet":
        """A GraspSet for an :class:`~bimanwarp.objects.ObjectModel` (its mesh, density, friction, scale)."""
        return cls(
            pose=pose, contacts=contacts, energy=energy, terms=dict(terms), object_name=obj.name,
            object_vertices=obj.vertices, object_faces=obj.faces, object_density=obj.density,
            object_friction=obj.friction, object_scale=obj.scale, meta=dict(meta or {}),
        )

    def object_model(self):
        """The grasps' object as an :class:`~bimanwarp.objects.ObjectModel` (through
        :func:`~bimanwarp.objects.make_object`: its mesh, name, density and friction)."""
        from .objects import make_object

        return make_object(self.object_vertices, self.object_faces, self.object_name, density=self.object_density,
                           friction=self.object_friction)

    def __len__(self) -> int:
        return len(self.pose)

    def meta_json(self) -> str:
        try:
            return json.dumps(self.meta, sort_keys=True, allow_nan=True)
        except (TypeError, ValueError) as e:
            raise BimanwarpError(f"GraspSet.meta must be JSON-serializable: {e}") from None

    def select(self, idx) -> "GraspSet":
        """The grasps ``idx`` (int, slice, index array or boolean mask) as a new GraspSet (same object)."""
        try:
            i = np.atleast_1d(np.arange(len(self))[idx])
        except (IndexError, TypeError, ValueError) as e:
            raise BimanwarpError(f"GraspSet.select: bad index ({e})") from None
        return GraspSet(
            pose=self.pose[i], contacts=self.contacts[i], energy=self.energy[i], terms={k: v[i] for k, v in self.terms.items()},
            object_name=self.object_name, object_vertices=self.object_vertices, object_faces=self.object_faces,
            object_density=self.object_density, object_friction=self.object_friction, object_scale=self.object_scale,
            meta=json.loads(self.meta_json()),
        )

    def equals(self, other: "GraspSet", mesh_atol: float = 0.0) -> bool:
        """Exact equality of every array and field (object vertices within ``mesh_atol``)."""
        if not isinstance(other, GraspSet) or set(self.terms) != set(other.terms):
            return False
        same = all(np.array_equal(getattr(self, k), getattr(other, k)) for k in ("pose", "contacts", "energy", "object_faces"))
        same &= all(np.array_equal(self.terms[k], other.terms[k]) for k in self.terms)
        same &= self.object_vertices.shape == other.object_vertices.shape and bool(
            np.allclose(self.object_vertices, other.object_vertices, rtol=0, atol=mesh_atol)
        )
        return same and all(getattr(self, k) == getattr(other, k) for k in ("object_name", *_SCALAR_FIELDS, "meta"))

    # -- files
    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the ``.npz`` file (keys in the module doc)."""
        data: dict[str, np.ndarray] = {k: getattr(self, k) for k in _ARRAY_FIELDS}
        data.update({f"term_{k}": v for k, v in self.terms.items()})
        data.update({k: np.float64(getattr(self, k)) for k in _SCALAR_FIELDS})
        data.update(object_name=np.str_(self.object_name), meta=np.str_(self.meta_json()), format=np.str_(NPZ_FORMAT))
        return data

    def save_npz(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (keys in the module doc); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:  # a file object: numpy would otherwise append ".npz" to other suffixes
            np.savez_compressed(f, **self.arrays())
        return path

    @classmethod
    def load_npz(cls, path: str | Path) -> "GraspSet":
        """Read a file written by :meth:`save_npz` (BimanwarpError if missing, corrupt or incomplete)."""
        path = Path(path)
        if not path.is_file():
            raise BimanwarpError(f"{path}: no such grasp file")
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except NPZ_READ_ERRORS as e:
            raise BimanwarpError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from None
        if str(d.get("format", "")) != NPZ_FORMAT:
            raise BimanwarpError(f"{path}: not a bimanwarp grasp file (no format = {NPZ_FORMAT!r})")
        need = [*_ARRAY_FIELDS, *_SCALAR_FIELDS, "object_name", "meta"]
        missing = [k for k in need if k not in d]
        if missing:
            raise BimanwarpError(f"{path}: grasp file lacks {', '.join(missing)}")
        try:
            meta = json.loads(str(d["meta"]))
        except json.JSONDecodeError as e:
            raise BimanwarpError(f"{path}: meta is not valid JSON ({e})") from None
        terms = {k[5:]: v for k, v in d.items() if k.startswith("term_")}
        try:
            return cls(
                **{k: d[k] for k in _ARRAY_FIELDS}, terms=terms, object_name=str(d["object_name"]),
                **{k: float(d[k]) for k in _SCALAR_FIELDS}, meta=meta,
            )
        except BimanwarpError as e:
            raise BimanwarpError(f"{path}: {e}") from None


__all__ = ["ENERGY_TERMS", "GraspSet", "NPZ_FORMAT"]
