"""Every number of the protocol lives here once (paper defaults, see ../shared/REFERENCE.md).

Later stages (energy weights, MALA schedule, validation protocols) add their dataclasses here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Definition of an object's *diameter*, used everywhere (scaling, experiments): the largest
#: distance between two points of the object, i.e. the largest distance between two vertices
#: of its convex hull. A sphere of diameter d has diameter d; a cube of side s has s*sqrt(3).
DIAMETER_DEFINITION = "max distance between two points of the object (convex-hull vertices)"


@dataclass(frozen=True)
class ObjectConfig:
    """How meshes become simulation-ready objects."""

    density: float = 2500.0  #: kg/m^3 (paper main table)
    friction: float = 3.0  #: paper protocol friction, hands and object
    #: Without a requested diameter, a mesh whose diameter falls outside this range (metres)
    #: is rejected as "wrong units" (e.g. millimetres read as metres).
    plausible_diameter: tuple[float, float] = (0.005, 5.0)
    #: Relative volume below which a mesh counts as flat (volume / diameter^3).
    min_relative_volume: float = 1e-6
    #: Surface points sampled on the object (hand-in-object penetration, DDPM conditioning).
    n_surface_points: int = 2048
    #: Largest distance a signed-distance query searches (metres).
    sdf_max_dist: float = 10.0
    #: Merge vertices closer than this before repair (metres, after scaling to the input units).
    merge_tolerance: float = 1e-9


@dataclass(frozen=True)
class Config:
    objects: ObjectConfig = field(default_factory=ObjectConfig)


DEFAULT = Config()
