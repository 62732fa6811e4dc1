"""The one exception type users see for bad input (never a crash inside a kernel)."""

import zipfile
import zlib

#: What reading a damaged or truncated ``.npz`` raises (zlib.error: a flipped bit inside a compressed member);
#: every reader of grasp files, shards and caches turns these into a clear error or a rebuild.
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)


class BimanwarpError(Exception):
    """Base class: a clear, one-line message about what is wrong with the input."""


class ObjectError(BimanwarpError):
    """A mesh or object that cannot be used (empty, NaN, not closed, zero volume, ...)."""


class SceneError(BimanwarpError):
    """A USD stage without usable object prims, or a malformed prim (message names the prim)."""


class AssetError(BimanwarpError):
    """A missing or inconsistent hand asset."""


def relabelled(err: Exception, name: str, label: str) -> str:
    """``err``'s message with its leading ``"name: "`` (an object's name, as make_object starts its errors)
    replaced by ``label: `` (the file or stage:/prim the user gave), so the error names the input once."""
    msg = str(err)
    return f"{label}: {msg[len(name) + 2:]}" if msg.startswith(f"{name}: ") else f"{label}: {msg}"
