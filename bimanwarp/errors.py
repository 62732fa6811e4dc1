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
