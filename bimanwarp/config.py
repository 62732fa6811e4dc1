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
    #: Cells along the longest side of the coarse exact-SDF grid that bounds the SDF (speed only).
    sdf_grid_cells: int = 48
    #: Merge vertices closer than this before repair (metres, after scaling to the input units).
    merge_tolerance: float = 1e-9


@dataclass(frozen=True)
class EnergyWeights:
    """Weights of E = fc E_fc + dis E_dis + pen E_objpen + spen E_selfpen + bimpen E_bimpen
    + joints E_joint + vew E_vew (public BimanGrasp code's defaults)."""

    fc: float = 1.0
    dis: float = 100.0
    pen: float = 125.0
    spen: float = 10.0
    bimpen: float = 10.0  #: inter-hand penetration (the public code folds it into spen)
    joints: float = 1.0
    vew: float = 0.5

    def as_tuple(self) -> tuple[float, ...]:
        """In the order of :data:`bimanwarp.grasps.ENERGY_TERMS`."""
        return (self.fc, self.dis, self.pen, self.spen, self.bimpen, self.joints, self.vew)


@dataclass(frozen=True)
class EnergyConfig:
    weights: EnergyWeights = field(default_factory=EnergyWeights)
    #: object surface points tested against the hands' capsules/boxes (E_objpen, object -> hand)
    n_object_points: int = 1024
    #: floor of det(G G^T) in E_vew = det(G G^T)^(-1/2) (contacts on one line make it 0)
    vew_det_floor: float = 1e-12


@dataclass(frozen=True)
class MalaConfig:
    """MALA with RMSProp preconditioning (paper Sec. III-B, public-code defaults)."""

    steps: int = 10000
    step_size: float = 0.005  #: s_k = step_size * step_decay ** (k // step_period)
    step_decay: float = 0.95
    step_period: int = 50
    temperature: float = 18.0  #: T_k = temperature * temp_decay ** (k // temp_period)
    temp_decay: float = 0.95
    temp_period: int = 30
    mu: float = 0.98  #: RMSProp decay of the batch-mean squared gradient
    noise: float = 0.1  #: Langevin noise factor: noise * sqrt(2 s T / sqrt(v))
    switch_prob: float = 0.5  #: contact switch probability min(switch_prob sqrt(T/T0), switch_max)
    switch_max: float = 0.9
    #: clamp proposed joint angles to their limits (the public code's joint_limit_clamp);
    #: without it only E_joint keeps them in range
    clamp_joints: bool = True


@dataclass(frozen=True)
class InitConfig:
    """DexGraspNet-style initialization on an inflated convex hull (both hands)."""

    inflate: float = 0.2  #: radial inflation of the convex hull where approach points are drawn (m)
    distance: tuple[float, float] = (0.2, 0.3)  #: palm root backed off from the hull along the approach (m)
    cone: float = 0.5235987755982988  #: approach jitter half-angle (pi/6)
    #: approach direction in the hand frame: the palm normal tilted 30 deg towards the fingers
    approach_tilt: float = 1.0471975511965976  #: angle from the finger axis (pi/3), as DexGraspNet
    jitter: float = 0.1  #: joint sigma = jitter * (upper - lower), truncated to the limits
    n_contacts: int = 4  #: contact points per hand


@dataclass(frozen=True)
class Thresholds:
    """A grasp is "clean" when E_fc, E_dis and E_objpen are below these."""

    fc: float = 0.45
    dis: float = 0.005  #: m
    pen: float = 0.001  #: m


@dataclass(frozen=True)
class Config:
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    mala: MalaConfig = field(default_factory=MalaConfig)
    init: InitConfig = field(default_factory=InitConfig)
    thresholds: Thresholds = field(default_factory=Thresholds)


DEFAULT = Config()
