"""bimanwarp: bimanual dexterous grasp synthesis, validation and learning on NVIDIA Warp."""

from .config import DEFAULT, Config, ObjectConfig
from .errors import AssetError, BimanwarpError, ObjectError, SceneError

__version__ = "0.1.0"

__all__ = ["DEFAULT", "Config", "ObjectConfig", "AssetError", "BimanwarpError", "ObjectError", "SceneError"]
