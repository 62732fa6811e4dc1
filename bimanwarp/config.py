"""Every number of the protocol lives here once (paper defaults, see ../shared/REFERENCE.md).

Later stages (energy weights, MALA schedule, validation protocols) add their dataclasses here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace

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
    #: The grid reaches this far past the object's bounding box (metres; at least 2 cells): outside
    #: it the SDF is bounded by the distance to the box alone, too loose for hands on the object.
    sdf_grid_margin: float = 0.03
    #: Merge vertices closer than this before repair (metres, after scaling to the input units);
    #: trimesh's own processing merges to 1e-8 (``trimesh.tol.merge``) in any case, so only a larger value merges more.
    merge_tolerance: float = 1e-9
    #: Self-intersection check: a segment must cross a triangle's interior by more than this
    #: fraction of the triangles' edges (barycentric / segment parameter) to count. float32
    #: points carry ~1e-8 m of rounding, 3e-6 of a 5 mm edge: at 1e-6 a library basin written
    #: to OBJ (vertices rounded by 5e-9 m) read back with 4 "crossings" where two rims touch.
    self_intersection_tolerance: float = 1e-4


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
    #: object mesh vertices added to those points (farthest-point subset beyond this many)
    max_object_vertices: int = 2048
    #: floor of det(G G^T) in E_vew = det(G G^T)^(-1/2) (contacts on one line make it 0)
    vew_det_floor: float = 1e-12
    #: E_vew weight in single-hand mode (the left-/right-only and Uni2Bim baselines). The paper's
    #: unimanual baselines follow DexGraspNet, whose energy has no E_vew (a BimanGrasp addition);
    #: over one hand's 4 contacts it also stalls the approach (basin_000 at 0.2 m, 8 grasps x
    #: 4,000 steps: contacts 5.7-11.8 cm summed over the 4 with it, 0.5-1.8 cm without).
    single_hand_vew: float = 0.0
    #: how a contact candidate meets the object in E_dis / E_fc / E_vew. "sphere": the capsule
    #: around the candidate (its axis point with the capsule radius, HandPair.contact_spheres), so
    #: E_dis = 0 where the capsule touches the surface; "point": the candidate on the capsule's
    #: surface itself (the paper's public code), which sits a few mm from where the capsule
    #: touches, so E_dis and E_objpen pull against each other.
    contact_model: str = "sphere"
    #: squeeze built into the grasp (m): E_dis aims each contact this deep into the object and
    #: E_objpen counts only depth beyond it, so a PD hand holding the grasp pose presses on the
    #: object instead of touching it with zero force (the validator's 1.5 mm penetration check
    #: is unchanged and still applies). 0: contacts at the surface (the paper). Measured (demo
    #: basin 3.95 kg, paper protocol, 2 x 16 grasps x 10,000 steps, sphere contacts; README
    #: "Grasp quality"): no preload and no hard limit -> 9/32 passed; 0.0005 with the limit off
    #: -> 5/32 (self-penetration); 0.0005 with MalaConfig.hard_penetration 0.0005 -> 17/32
    #: (1 penetration failure); 0.001 with the limit -> 17/32 (7 penetration failures,
    #: hand-object depth up to 2.6 mm). Failed grasps drop the object completely (free fall);
    #: held ones move < 1.5 cm: a contact that only touches carries no force. Must stay below
    #: the thinnest capsule radius (7 mm; Energy checks).
    preload: float = 0.0005


@dataclass(frozen=True)
class MalaConfig:
    """MALA with RMSProp preconditioning (paper Sec. III-B, public-code defaults)."""

    #: 5,000 steps x 2 chains per grasp (``oversample``); the paper's plain run is
    #: ``steps=10000, oversample=1`` (``synth --steps 10000 --oversample 1``).
    steps: int = 5000
    step_size: float = 0.005  #: s_k = step_size * step_decay ** (k // step_period)
    step_decay: float = 0.95
    step_period: int = 50
    temperature: float = 18.0  #: T_k = temperature * temp_decay ** (k // temp_period)
    temp_decay: float = 0.95
    temp_period: int = 30
    mu: float = 0.98  #: RMSProp decay of the batch-mean squared gradient
    #: RMSProp statistic per chain instead of the batch mean (the public code's): with the batch
    #: mean, the chains with the largest gradients (a deep penetration, E_fc near an edge) set
    #: every chain's step; per chain, each steps by its own gradient scale. Off: it lowers the
    #: final E_fc but not the failures (CPU, paper protocol: demo basin 75/96 against 63/96 over
    #: two seeds, 8 library objects at 0.2 m 114/128 against 123/128; README "Grasp quality" 10).
    rmsprop_per_chain: bool = False
    noise: float = 0.1  #: Langevin noise factor: noise * sqrt(2 s T / sqrt(v))
    switch_prob: float = 0.5  #: contact switch probability min(switch_prob sqrt(T/T0), switch_max)
    switch_max: float = 0.9
    #: clamp proposed joint angles to their limits (the public code's joint_limit_clamp);
    #: without it only E_joint keeps them in range
    clamp_joints: bool = True
    #: Hard limit on the hands' self- and inter-hand penetration (m, the unweighted E_selfpen /
    #: E_bimpen, sums of keypoint/point depths; 0 = off, the public code's behaviour): the
    #: Metropolis step rejects a proposal that takes one of ``hard_terms`` above this and above
    #: its current value -- a state beyond it may only move toward it, as ``clamp_joints`` does
    #: for the joint limits. Why: at the early temperatures (T ~ 1-18) a 10 mm finger-into-finger
    #: overlap costs spen * 0.01 = 0.1 and is accepted freely; its gradient cannot undo it later,
    #: because RMSProp's batch-mean normalization is dominated by E_fc's gradient (10^2-10^5 per
    #: unit near mesh edges, from the contact normals) and because an adjacent finger that has
    #: crossed the other's axis is pushed *through* it, into the joint limit. Measured (demo
    #: basin, paper protocol, 16 grasps x 10,000 steps, seeds 0 and 1): off, 7 of 32 grasps
    #: failed the penetration check, all by adjacent-finger overlap (3-14 mm); at 0.0005, 2 of 32
    #: (both hand-object, 1.6 and 2.3 mm; self-penetration <= 0.5 mm in all 32) -- but success
    #: stayed 8 of 32 while the grasps touched the object without squeezing it. With
    #: ``EnergyConfig.preload`` 0.0005 the limit decides: off, 5/32 passed (19 of 32 held, 18
    #: penetration failures, 17 of them self-penetration 1-15 mm); 0.0005, 17/32 (1 penetration
    #: failure). 0.0005 leaves the 1.5 mm check room for hand-object contact; 0 = off.
    hard_penetration: float = 0.0005
    hard_terms: tuple = ("selfpen", "bimpen")
    #: Candidates per returned grasp (>= 1; 1 = the paper's plain run). With K > 1, ceil(K B)
    #: chains start, run the first ``select_step`` steps (None: all of them), and only the B best
    #: by ``select_by`` go on (or are returned). Default: K = 2 over 5,000 steps, cut at the end
    #: by E_fc -- the same chain-steps per returned grasp as the paper's plain 10,000-step run,
    #: whose second half changes no outcome (README "Grasp quality", item 6). Why: success falls
    #: steeply with the final E_fc (demo basin, 192 plain 5,000-step grasps: 92 % of those below
    #: E_fc 0.3 pass the paper protocol, 20 % of those at 0.8-2) while a heavier fc weight or a cut at step 4,000
    #: moved neither (item 7, 8); the best half of two chains by final E_fc passes the paper
    #: protocol far more often than a plain run: 189/288 = 65.6 % against 91/192 = 47.4 % (item 8).
    oversample: float = 2.0
    #: step after which the candidates are cut to B; None = at the end of the run. A cut at
    #: 4,000 (where the energy ranking is final: Spearman 0.97 at 3,750 with the final one) is
    #: 10 % cheaper at K = 2 but gained nothing measurable (item 5, 8).
    select_step: int | None = None
    #: What the cut keeps: "energy" -- the B of lowest total energy; "fc" -- the B of lowest
    #: E_fc, the term that predicts the lift test best; "check" -- first the candidates that pass
    #: the validator's geometric checks (:class:`PenetrationCheck`: penetration total <=
    #: ``max_total``, clearance <= ``contact_distance``; no simulation), then by E_fc among them and
    #: among the rest. Why "check": DDPM samples fail mostly by penetration, which E_fc does not rank
    #: (README "BimanGrasp-DDPM").
    select_by: str = "fc"


SELECT_BY = ("energy", "fc", "check")  #: the choices of ``MalaConfig.select_by``
AUGMENTS = ("none", "z", "so3")  #: the choices of ``ddpm.train.TrainConfig.augment``
#: the choices of ``ddpm.train.ModelConfig.kind``: BimanGrasp-DDPM and the paper's CVAE baseline
MODEL_KINDS = ("ddpm", "cvae")
SQUEEZE_RULES = ("joint", "contact")  #: the choices of ``LiftProtocol.squeeze_rule``
#: The detection gap (m) of a collision pass made once per control step (``LiftProtocol.contact_gap``'s default, and
#: ``--contacts newton``'s): with it, one pass per control step gives the verdicts of a pass every substep (Newton's
#: pipeline: 48 / 48 demo grasps; MuJoCo-Warp's own contacts: 151 / 152 grasps and 911 / 912 trials; README "Validation in Newton")
CONTACT_GAP = 0.002
NEWTON_CONTACT_GAP = CONTACT_GAP
BROAD_PHASES = ("explicit", "sap", "nxn")  #: the choices of ``LiftProtocol.broad_phase`` (Newton's modes)
CONTACT_PIPELINES = ("mujoco", "newton")  #: the choices of ``LiftProtocol.contacts``
DAMPING_MODES = ("drive", "joint")  #: the choices of ``LiftProtocol.damping``
STATE_SYNC_MODES = ("control", "substep")  #: the choices of ``LiftProtocol.state_sync``
HESSIAN_MODES = ("auto", "one_tile", "mujoco_warp")  #: the choices of ``LiftProtocol.hessian``
SCREEN_AUTO = -1  #: ``LiftProtocol.screen_substeps`` "auto": :data:`SCREEN_AUTO_CUDA` on CUDA (1,000 grasps or more), else off
#: the substeps of the "auto" screen on CUDA (the paper protocol; on an H100 1.41x at 3,500 grasps, every verdict the same,
#: and 505.6 grasps/s at 8,000 against 308.1 without a screen in the session before)
SCREEN_AUTO_CUDA = 5
#: ... for lift tests of at least this many grasps: where the screen was timed faster on a GPU (1,000 and up; H100: 250.3
#: against 224.7 grasps/s at 1k with the screen at 6, 2026-12-24c). Below, its companion's pass at the full substeps,
#: bound by kernel launches, may cost more than the screen saves (not timed); the datasets' and sweeps' 128 grasps an
#: object run unscreened, as before.
SCREEN_AUTO_MIN_GRASPS = 1000
ENGINES = ("mujoco_warp", "mujoco_c")  #: the choices of ``LiftProtocol.engine``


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
    """A grasp is "clean" when E_fc, E_dis and E_objpen are below these (the paper's numbers).

    They apply to the terms as optimized: with ``EnergyConfig.preload`` > 0, E_dis counts each
    contact's distance from its target depth (8 contacts exactly at the surface score
    8 x preload) and E_objpen only depth beyond the preload, so "clean" is not the paper's
    surface-based criterion then; the validator's penetration check is, and stays unchanged."""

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


# ----------------------------------------------------------------------------- validation
#: Gravity directions of the six lift trials, in the object frame (DexGraspNet's convention
#: for the paper's "random rotations"): -x, +x, -y, +y, -z, +z.
TRIAL_DIRECTIONS = ((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0), (0.0, 0.0, 1.0))


def collision_pass_text(period: int) -> str:
    """``"a collision pass every K substeps"`` (``"every substep"`` for 1), as the CLI and result summaries say it."""
    return "a collision pass every substep" if period == 1 else f"a collision pass every {period} substeps"


@dataclass(frozen=True)
class LiftProtocol:
    """The paper's lift test (../shared/REFERENCE.md, "Validation protocol"), on Newton + MuJoCo-Warp.

    Both hands are fixed in space at the grasp pose; each of the 44 joints is a PD drive toward
    its grasp value (the asset's tendons and actuators are not used); the object is free.
    """

    kp: float = 1000.0  #: PD stiffness, N m / rad
    kd: float = 10.0  #: PD damping, N m s / rad
    #: Torque limit of every PD drive (N m), clamping its P term (``damping`` "joint"; P + D with "drive"). Chosen as about twice
    #: the strongest Shadow Hand actuator of the asset (THJ4, 2.37 N m; the fingers' are
    #: 0.72-0.9 N m): strong enough that the drive, not the limit, holds a grasp that is
    #: geometrically sound, weak enough that a finger cannot hold kilograms by itself.
    torque_limit: float = 5.0
    #: Where Kd acts (one of ``DAMPING_MODES``): "joint" (default since 2026-12-23) = as the joint's viscous
    #: damping (MuJoCo ``dof_damping``), outside the clamp, so ``torque_limit`` bounds the P term only;
    #: "drive" = in the PD drive, P + D clamped together (MuJoCo's position actuator with kv, Newton's
    #: target_kd; every figure before 2026-12-23). The same static holding torque either way (D vanishes at
    #: rest); they differ while a drive is saturated: MuJoCo-Warp >= 4 drops a clamped actuator's velocity
    #: derivative from the implicit integrator, so a saturated "drive" is damped explicitly (Kd dt / armature
    #: = 20 at 8 substeps) and chatters: the strict protocol's verdicts then change with the substeps (8 -> 32:
    #: 1 -> 8 of 9 grasps) while "joint" damping, always implicit, gives the 32-substep verdicts at 8, and the
    #: same verdicts under MuJoCo-Warp 3.17 and 4.1 (README "Validation in Newton", strict protocol). The paper
    #: protocol's verdicts are the same with either.
    damping: str = "joint"
    #: Joint armature (kg m^2): the asset's own value for every hinge (robot0:asset_class).
    armature: float = 0.001
    gravity: float = 9.8  #: m/s^2
    duration: float = 2.0  #: s (120 control steps at 60 Hz)
    control_hz: float = 60.0
    #: Physics substeps per control step: dt = 1 / (60 * 16) = 1.04 ms (16 since 2026-12-23; 8 = 2.08 ms
    #: before, every earlier figure). PD with Kp 1000 on the 0.001 kg m^2 armature is stable at either
    #: (implicitfast integrates Kd implicitly), but the verdicts are not converged at 8: on the 48 default
    #: demo grasps (paper protocol) 8 / 16 / 32 substeps pass 31 / 35 / 36, 8 and 32 agree on 89.6 % of the
    #: verdicts and 16 and 32 on 97.9 %; every grasp that flips holds at the finer step (stick-slip under
    #: soft contacts: a slow creep turns into a slide at 8), with either damping mode and with multiccd
    #: contacts too (README "Validation in Newton").
    substeps: int = 16
    #: Screening (0 = off; -1 = "auto", the default: :data:`SCREEN_AUTO_CUDA` substeps on CUDA for lift tests of
    #: :data:`SCREEN_AUTO_MIN_GRASPS` grasps or more, else off, see :meth:`on_device`): every trial runs first at this many substeps (fewer than ``substeps``), and
    #: only the trials that fail there -- or move more than ``screen_margin`` x the thresholds -- run again at
    #: ``substeps``, whose result then stands. A coarser step is the stricter test (soft-contact creep turns into a
    #: slide sooner; on the CPU and GPU runs of README "Validation in Newton", every grasp whose verdict changes with
    #: the substeps fails at the coarser and holds at the finer), so a trial held at the screen is held at ``substeps``
    #: and the verdicts are those of ``substeps`` everywhere; the trials held at the screen keep the screen's motion.
    #: The re-runs use a second, smaller model (``screen_capacity`` x the worlds; more re-runs take more passes; 0.12:
    #: the screen at 5 re-runs ~9 % of the demo grasps' trials).
    #: On an H100 at 8,000 grasps the screen at 5 validates 502.7 / 505.8 grasps/s against 307 without (2026-12-24,
    #: docs/experiments_gpu/2026-12-24d_h100/), every verdict the same on 3,500 of 3,500 grasps; on the CPU, where the
    #: tests run, "auto" keeps every trial at ``substeps``.
    screen_substeps: int = -1
    screen_margin: float = 0.5
    screen_capacity: float = 0.12
    #: Success: object displacement relative to the hands (object frame) below this in every trial (m).
    threshold: float = 0.02
    friction: float = 3.0  #: hands and object (the object's own value is ignored by the protocol)
    density: float = 2500.0  #: kg/m^3; mass = density x mesh volume
    directions: tuple = TRIAL_DIRECTIONS
    #: Optional finger closing before gravity starts (DexGraspNet-style validators do it):
    #: every joint whose link chain is within ``close_distance`` of the object has its PD
    #: target moved by this many radians in the direction that pushes that chain into the
    #: object (sign of d(clearance)/dq by finite differences), clipped to the joint limits.
    #: 0 = off (default): targets are the grasp's joint values.
    close_fingers: float = 0.0
    close_distance: float = 0.005  #: m
    #: s over which the PD targets move linearly from the grasp's joint values to the closed
    #: targets (``close_fingers``), as DexGraspBench interpolates its grasp -> squeeze controls;
    #: 0 = they jump at t = 0. Counts within the run (the settle phase of the strict protocol).
    target_ramp: float = 0.0
    #: How ``close_fingers`` closes (:func:`bimanwarp.validate.closed_targets`; one of
    #: ``SQUEEZE_RULES``): "joint" = every
    #: joint near the object turns ``close_fingers`` rad toward it; "contact" = the damped
    #: least-squares joint step that pushes every contact ``squeeze_depth`` m along its inward
    #: normal (``squeeze_damping`` m^2; each joint's step at most ``close_fingers`` rad).
    squeeze_rule: str = "joint"
    squeeze_depth: float = 0.005
    squeeze_damping: float = 1e-4
    #: MuJoCo-Warp solver settings.
    cone: str = "elliptic"  #: friction cone; elliptic is the faithful one for mu = 3
    impratio: float = 10.0  #: friction-to-normal impedance ratio: hard friction, no creep slip
    iterations: int = 50
    ls_iterations: int = 25
    integrator: str = "implicitfast"
    solver: str = "newton"  #: constraint solver: "newton" or "cg"
    tolerance: float = 1e-8  #: solver early-termination tolerance (MuJoCo's default; MuJoCo-Warp floors it at 1e-6 in float32)
    ls_tolerance: float = 0.01  #: line-search tolerance (MuJoCo's default)
    ccd_iterations: int = 35  #: GJK/EPA iterations of convex collision (MuJoCo's default)
    jacobian: str = "auto"  #: constraint Jacobian: "dense", "sparse" or "auto" (MuJoCo's default; sparse here)
    #: Collision detection (one of ``CONTACT_PIPELINES``): "mujoco" = MuJoCo-Warp's own, every substep
    #: (the default, every figure of the README); "newton" = Newton's ``CollisionPipeline`` (GJK/MPR,
    #: ``broad_phase``) whose contacts the solver takes (``use_mujoco_contacts=False``), run every
    #: ``collide_every`` substeps: between two passes the solver re-evaluates each contact's distance
    #: from the bodies' current poses (Newton's fast path), and ``contact_gap`` makes pairs that close
    #: in the meantime contacts beforehand (inactive until they touch: MuJoCo's rows need dist < 0).
    contacts: str = "mujoco"
    #: Vertices of the hull MuJoCo-Warp collides each convex piece with (Newton's ``Mesh.maxhullvert``; Newton's
    #: default 64 simplifies bigger pieces, e.g. the demo basin's 153-vertex bottom, which MuJoCo-Warp's support
    #: search then reads by its hull graph: contacts up to 0.2 mm shallower than the piece's); 0 = every vertex of the piece
    hull_vertices: int = 64
    #: Contact stiffness: every geom's solref time constant (s); None = MuJoCo's default 0.02, which every published
    #: figure uses. Stiffer contacts (10, 5 ms) hold more of the demo grasps and bring the two pipelines together
    #: (README "Collision pipeline"); MuJoCo raises a value below 2 physics steps to 2 steps (its refsafe rule).
    contact_timeconst: float | None = None
    #: MuJoCo-Warp's multi-point convex contacts (up to 4 per geom pair instead of 1; Newton's ``enable_multiccd``)
    multiccd: bool = False
    #: MuJoCo's noslip solver: after each substep's main solve, this many projected Gauss-Seidel sweeps re-solve
    #: the contact friction with the unregularized Delassus operator (normal forces kept), so a contact inside its
    #: friction cone sticks instead of creeping at the soft model's slip velocity; 0 = off (MuJoCo's default, every
    #: published figure). 10 holds 46 instead of 35 of the 48 demo grasps (README "Friction creep")
    noslip_iterations: int = 0
    #: Substeps per collision pass K (a divisor of ``substeps``); 0 (the default since 2026-12-24) = one pass per control
    #: step (K = ``substeps``, :attr:`collision_period`); 1 = every substep (every figure before 2026-12-24).
    #: contacts="mujoco": MuJoCo-Warp's own detection runs every K substeps and its contacts are refreshed on the
    #: substeps between (distance along the normal and midpoint from witness points that move with their geoms;
    #: validate._ContactReuse): on 152 grasps (Warp CPU, 16 substeps; the demo basin and 4 library objects, both protocols)
    #: the verdicts of a pass every substep for 151 and 911 of the 912 trials (the one flip ends 19.9 against 23.2 mm out),
    #: 1.37-1.41x faster there (paired bench, B = 8; README "Validation in Newton").
    #: contacts="newton": Newton's pipeline runs every K substeps.
    collide_every: int = 0
    #: How often Newton's State and MuJoCo-Warp's Data meet (one of ``STATE_SYNC_MODES``; contacts="mujoco"): "control"
    #: (the default since 2026-12-24) = MuJoCo-Warp's Data carries the state through a control step's substeps: the
    #: PD targets and external forces go in once per control step, the state comes back into Newton's State once per
    #: control step (``validate.LiftTest._native_control_step``), and Newton's State is pushed in only at the start of
    #: a run; "substep" = ``SolverMuJoCo.step`` every substep, which pushes Newton's State in and pulls it back
    #: (coordinates converted both ways, forward kinematics) every substep (every figure before 2026-12-24). The same
    #: physics: only the float32 round trip of the free joint's coordinates every substep is gone.
    #: contacts="newton" always steps per substep (its contacts are converted from Newton's State every substep).
    state_sync: str = "control"
    #: MuJoCo-Warp's deterministic mode (Newton's ``SolverMuJoCo(deterministic=warp.DeterministicMode.RUN_TO_RUN)``):
    #: canonical contact and constraint-row order and deterministic reductions, so that a CUDA run repeats bit for bit
    #: (a CPU run does anyway). Off (the default): contacts come in atomic order on CUDA, which can move a marginal
    #: trial's float32 result from run to run. Not part of the dataset config hash (the same physics).
    deterministic: bool = False
    #: How MuJoCo-Warp's Newton solver factors each world's Hessian (one of ``HESSIAN_MODES``): the lift test's 50
    #: degrees of freedom (44 hand joints, the object's 6) are just past MuJoCo-Warp's one-tile limit (48), so by its own
    #: choice ("mujoco_warp") it factors them blocked, in 16 x 16 tiles of a 64-wide matrix; "one_tile" factors them as
    #: one 52-wide tile; "auto" = "one_tile" on every device: 1.07-1.10x the lift test's speed on the CPU, the same
    #: verdicts on 96 demo grasps (docs/experiments_cpu/one_tile/); on an H100 236.2 against 224.7 grasps/s at 1k (the
    #: same 1,000 verdicts) and 323.7 against 308.1 at 8k (docs/experiments_gpu/2026-12-24c_h100/). The same physics to
    #: float32 round-off; not part of the dataset config hash.
    hessian: str = "auto"
    #: MuJoCo-Warp's Newton solver rebuilds and factors each world's Hessian at the end of every iteration and only then
    #: tests convergence, so a world that converges in its first iteration (most of them here) pays for a Hessian it never
    #: uses. On: the same test runs first, with g^T M^-1 g bounding the Newton decrement g^T H^-1 g from above (H >= M),
    #: and the rebuild skips the worlds it passes (bimanwarp.kernels.early_convergence): the same iterations and the same
    #: motion, bit for bit on the CPU. Not part of the dataset config hash.
    early_convergence: bool = True
    #: MuJoCo-Warp's collision and solver contexts for this test's Data built once and kept (validate._KeptScratch).
    #: Off, MuJoCo-Warp allocates them at every collision pass and every solve: 1.05 MB per world and control step on
    #: the demo basin (measured on the CPU), which on CUDA the control step's captured graph owns. The same results, bit
    #: for bit. Not part of the dataset config hash.
    kept_scratch: bool = True
    #: A run's unused worlds (a partly filled chunk; the screen's companion past its re-runs) simulate the last grasp
    #: with both hands raised 100 m (validate.PARKED_HANDS_OFFSET), without gravity or force: no contact with the
    #: object, fewer constraint rows. Off: plain copies of the last world, as before. Their results are ignored either
    #: way. The used worlds' verdicts are the same, unless the contact pool all worlds share overflowed: copies can fill
    #: it and force a capacity re-run that parked worlds avoid. Not part of the dataset config hash.
    park_unused: bool = True
    #: With a screen, over several chunks: each chunk's last companion pass (its trials re-run at the full substeps)
    #: waits for the next chunk's first run, and on CUDA the two run side by side, each on a CUDA stream of its own
    #: (validate.run_together): the companion, a small run bound by kernel launches rather than by its worlds, hides
    #: behind the big one. The same results; off by default until timed on a GPU (``bench_validate.py --chunk N
    #: --variant ...,overlap_companion=True``). Not part of the dataset config hash.
    overlap_companion: bool = False
    #: With a screen (0 = off, the default until timed on a GPU): after this many control steps of the screen's pass
    #: (0 < it < the protocol's steps; the strict protocol's settle steps count), the trials that moved most so far -- as
    #: many as the companion's worlds, each moved more than ``screen_early_move`` (m; the strict protocol: the larger of
    #: displacement and turn, each over its limit) -- start their re-run at the full substeps in the companion, beside
    #: the rest of the pass (on CUDA each on a stream of its own: validate.run_together). The trials the screen flags at
    #: the end that were not among them re-run after it, as without this option. The results are the screen's alone:
    #: a flagged trial takes its full-substep result, from the early pass or the one after; an early trial left
    #: unflagged keeps the screen's (its re-run was work for nothing). For one chunk, where ``overlap_companion`` has no
    #: next chunk to hide behind; the two options exclude each other. The companion is built at its full size. Measured
    #: on the CPU (docs/experiments_cpu/early_companion/): 79-91 % of the flagged trials are among the most moved at
    #: step 80 of 120. Not part of the dataset config hash.
    screen_early_step: int = 0
    screen_early_move: float = 5e-4
    #: What steps the physics (one of ``ENGINES``): "mujoco_warp" (the default, every device: the GPU's code, which the
    #: CPU tests check) or "mujoco_c", MuJoCo C on the CPU only: the same Newton model and MuJoCo model (Newton converts
    #: it once), each world stepped by ``mujoco.mj_step`` in threads (validate._MujocoC). MuJoCo C detects contacts at
    #: every substep (``collide_every`` does not apply) with its own collision code. On 24 demo grasps every verdict
    #: agreed with MuJoCo-Warp's (144 / 144 trials) and it ran ~4x faster on one core for a few grasps
    #: (docs/experiments_cpu/mujoco_c/). Other physics: part of the dataset config hash.
    engine: str = "mujoco_warp"
    #: m, detection distance of a pair beyond touching (half on each shape), for a collision pass that serves several
    #: substeps (as every geom's gap with contacts="mujoco": such a contact's row stays inactive until it touches;
    #: unused by MuJoCo-Warp's every-substep detection, K = 1)
    contact_gap: float = CONTACT_GAP
    broad_phase: str = "explicit"  #: contacts="newton": Newton's broad phase, "explicit" (the model's filtered pairs), "sap" or "nxn"
    #: Contact and constraint capacities **per world** (Newton 1.8 semantics; the contact pool,
    #: nconmax x worlds, is shared). Measured on the demo basin (16 convex pieces), 16 synthesized
    #: grasps: ~50 broadphase pairs and up to 54 constraint rows per world. njmax costs CPU time
    #: (1024 ran 2x slower than 256), so it is not oversized; an overflow makes validate()
    #: rebuild with both doubled (validate.CAPACITY_OVERFLOW), never a silent verdict.
    nconmax: int = 128
    njmax: int = 320
    #: Worlds per Newton model (= 6 x grasps per chunk); bigger batches run in chunks. On CUDA the chunk is also kept
    #: to what the device's free memory holds (validate.grasps_per_model), so that a smaller GPU runs more chunks
    #: instead of running out of memory.
    max_worlds: int = 49152

    @property
    def steps(self) -> int:
        return int(round(self.duration * self.control_hz))

    @property
    def dt(self) -> float:
        return 1.0 / (self.control_hz * self.substeps)

    def on_device(self, cuda: bool, n_grasps: int) -> "LiftProtocol":
        """This protocol as it runs on a CUDA device (``cuda``) or the CPU for a lift test of ``n_grasps`` grasps:
        ``screen_substeps`` "auto" (-1) becomes :data:`SCREEN_AUTO_CUDA` on CUDA for at least
        :data:`SCREEN_AUTO_MIN_GRASPS` grasps -- where that is fewer than ``substeps`` and, with ``collide_every``, a
        multiple of it, and under MuJoCo-Warp -- else 0 (off); any other value is kept."""
        if self.screen_substeps != SCREEN_AUTO:
            return self
        k = SCREEN_AUTO_CUDA
        ok = (cuda and int(n_grasps) >= SCREEN_AUTO_MIN_GRASPS and self.engine == "mujoco_warp" and k < self.substeps
              and (self.collide_every == 0 or k % self.collide_every == 0))
        return replace(self, screen_substeps=k if ok else 0)

    @property
    def collision_period(self) -> int:
        """Substeps per collision pass: ``collide_every``, or ``substeps`` where it is 0 (one pass per control step); 1
        under ``engine`` "mujoco_c" (MuJoCo C detects at every substep, whatever ``collide_every`` says)."""
        if self.engine == "mujoco_c":
            return 1
        return self.substeps if self.collide_every == 0 else self.collide_every

    @property
    def collision_pass(self) -> str:
        """:func:`collision_pass_text` of :attr:`collision_period`."""
        return collision_pass_text(self.collision_period)


@dataclass(frozen=True)
class PenetrationCheck:
    """Penetration check on the collision geometry (true depths in metres, no simulation).

    total = max(hand-in-object, object-in-hand) + inter-hand + self; fail above ``max_total``.
    """

    max_total: float = 0.0015  #: m
    #: Points along each capsule axis (depth = radius - SDF(axis point): exact up to the spacing).
    capsule_axis_points: int = 17
    #: Points along each edge of a box's surface grid (corners, edges and faces included).
    box_grid: int = 9
    #: Object surface points tested inside the hands' capsules/boxes (plus every mesh vertex).
    n_object_points: int = 8192
    #: A grasp whose hands keep more than this from the object "has no contact" (m).
    contact_distance: float = 0.005


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD convex decomposition of non-convex objects (the paper's choice for simulation)."""

    threshold: float = 0.05  #: CoACD concavity threshold
    max_convex_hull: int = -1  #: -1 = no limit
    preprocess_resolution: int = 50
    seed: int = 0
    #: An object whose volume is at least this fraction of its convex hull's is used as its hull.
    convex_ratio: float = 0.999
    #: vertices rounded to this many decimals (of a metre) before CoACD and its cache key, so
    #: that copies of one mesh a few ulps apart (e.g. reloaded from a grasp file) get the same pieces
    vertex_decimals: int = 8


@dataclass(frozen=True)
class ValidationConfig:
    lift: LiftProtocol = field(default_factory=LiftProtocol)
    penetration: PenetrationCheck = field(default_factory=PenetrationCheck)
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)

    def on_device(self, cuda: bool, n_grasps: int) -> "ValidationConfig":
        """This configuration as it runs on a CUDA device or the CPU for ``n_grasps`` grasps (:meth:`LiftProtocol.on_device`)."""
        lift = self.lift.on_device(cuda, n_grasps)
        return self if lift is self.lift else replace(self, lift=lift)


DEFAULT_VALIDATION = ValidationConfig()


# ----------------------------------------------------------------------------- object library, dataset, experiments
@dataclass(frozen=True)
class LibraryConfig:
    """The built-in object library (:mod:`bimanwarp.library`)."""

    n_objects: int = 100  #: objects of "library" without a count
    diameter: float = 0.3  #: metres, the diameter every library object is scaled to by default
    segments: int = 48  #: circular segments of bodies (basins, bottles, cylinders, ...)
    detail_segments: int = 16  #: circular segments of handles, knobs, rims (around their tube)
    #: edges shorter than this (metres, generator's natural size ~0.2-0.6 m) are collapsed after
    #: the booleans (manifold3d simplify), so no sliver triangle reaches make_object's repair
    simplify_tolerance: float = 1e-6
    #: draws of shape parameters tried per name until one gives a clean mesh (library_mesh)
    max_draws: int = 8
    #: names of seed s use indices s * index_block + i, so different seeds never share a name
    index_block: int = 1000


@dataclass(frozen=True)
class DatasetConfig:
    """The dataset pipeline (:mod:`bimanwarp.dataset`)."""

    grasps_per_object: int = 1024
    #: grasps optimized together (one MALA batch); None: all grasps of an object in one batch.
    #: Part of the config hash (RMSProp couples the grasps of a batch).
    batch_size: int | None = None
    #: key of a validator's per-grasp output that counts as "lifted" for the success rate
    success_key: str = "success"


@dataclass(frozen=True)
class DiversityConfig:
    """Diversity metric of :func:`bimanwarp.experiments.joint_entropy` (kept fixed)."""

    bins: int = 100  #: equal-width bins over each joint's [lower, upper] range
    paper: tuple[float, float] = (4.39, 0.47)  #: BimanGrasp's H_mean, H_std (nats)


LIBRARY = LibraryConfig()
DATASET = DatasetConfig()
DIVERSITY = DiversityConfig()


# ----------------------------------------------------------------------------- strict validation protocol
@dataclass(frozen=True)
class StrictProtocol(LiftProtocol):
    """The strict protocol (after BODex's MuJoCo benchmark / DexGraspBench ``fc_mocap``;
    ../shared/REFERENCE.md, "Validation protocol"), on the same Newton + MuJoCo-Warp scene as
    :class:`LiftProtocol` (hands fixed at the grasp pose, the same PD drives, torque limit,
    solver settings and substeps); every inherited field not overridden here keeps its value.

    Per world (grasp x trial; every trial starts from the grasp pose, its own fresh world):

    1. **Squeeze**: from t = 0 the PD targets move linearly, over ``target_ramp`` (0.25 s =
       the whole settle phase), from the grasp's joint values to the squeeze pose of the
       **contact rule** (:func:`bimanwarp.validate.contact_squeeze_targets`, DexGraspBench's
       ``squeeze_qpos`` and its interpolated grasp -> squeeze controls): every hand collision
       point within ``close_distance`` (5 mm) of the object is a contact, and the damped
       least-squares joint step moves the contacts ``squeeze_depth`` (5 mm) along their inward
       normals (each joint's step at most ``close_fingers`` = 0.1 rad, clipped to the limits).
       ``squeeze_rule="joint", target_ramp=0`` is the earlier rule: every joint whose links are
       within 5 mm turns 0.1 rad toward the object, the targets jumping at t = 0.
    2. **Settle**: ``settle`` s (0.25 s = 15 control steps) with no external force and no gravity.
    3. **Force**: a constant external force of ``force_per_kg`` N per kg of object mass (10 N/kg,
       about its weight) on the object's centre of mass, world (= initial object) frame, along
       the trial's direction (-x, +x, -y, +y, -z, +z), for ``duration`` s (2 s = 120 steps).

    Success of a trial: at the end, the object's centre of mass moved less than ``threshold``
    (5 cm) and the object turned less than ``rotation_threshold`` (15 deg), both measured from
    its pose at t = 0 (so motion caused by the squeeze counts too), relative to the fixed hands.
    """

    friction: float = 0.6  #: hands and object
    gravity: float = 0.0  #: no gravity: the external force replaces it
    threshold: float = 0.05  #: m, translation limit
    rotation_threshold: float = 0.2617993877991494  #: rad (15 deg)
    #: no screen on either device: the squeeze moves every trial, a fifth to a quarter of them re-ran at the full
    #: substeps and the screen was slower than none (docs/experiments_cpu/screen/)
    screen_substeps: int = 0
    close_fingers: float = 0.1  #: rad: the squeeze (always on in this protocol)
    close_distance: float = 0.005  #: m: contacts (collision points) this close to the object squeeze
    #: Measured on the same 64 of the 1,024 ``--oversample 4`` demo-basin grasps (Warp CPU): joint
    #: rule, jumping targets 22 pass (median over trials of the final motion 3.6 cm / 17.5 deg; on
    #: 12 of them the squeeze alone moved the object 0.9-16 cm and 4-73 deg before any force);
    #: joint rule ramped 29; contact rule jumping 40; contact rule ramped 47 (0.64 cm / 3.9 deg).
    squeeze_rule: str = "contact"
    target_ramp: float = 0.25  #: s: the squeeze ramps over the whole settle phase
    settle: float = 0.25  #: s of squeeze without external force before the force starts
    force_per_kg: float = 10.0  #: N per kg of object mass

    @property
    def settle_steps(self) -> int:
        return int(round(self.settle * self.control_hz))


STRICT_VALIDATION = ValidationConfig(lift=StrictProtocol())


# ----------------------------------------------------------------------------- viewer and renders
@dataclass(frozen=True)
class SceneLook:
    """Colours (RGB 0-255) and overlay sizes shared by ``bimanwarp view`` and ``bimanwarp render``."""

    object_color: tuple[int, int, int] = (190, 192, 200)
    hand_colors: tuple[tuple[int, int, int], tuple[int, int, int]] = ((232, 150, 96), (96, 156, 232))  #: right, left
    contact_color: tuple[int, int, int] = (220, 30, 40)
    normal_color: tuple[int, int, int] = (30, 160, 60)
    load_color: tuple[int, int, int] = (230, 40, 40)
    contact_radius: float = 0.005  #: m, contact point markers
    normal_length: float = 0.04  #: m, contact normal arrows (the object's inward surface normal)


@dataclass(frozen=True)
class ViewConfig:
    """``bimanwarp view``: the local web viewer (viser)."""

    host: str = "127.0.0.1"  #: local only unless --host says otherwise
    port: int = 8080
    playback_fps: float = 30.0  #: recording playback rate (the recording itself has 60 time codes per second)


@dataclass(frozen=True)
class RenderConfig:
    """``bimanwarp render``: offscreen MuJoCo renders, one tile per grasp."""

    n: int = 4  #: grasps (the first N after the filter) when none are named
    tile: tuple[int, int] = (480, 400)  #: width, height in pixels
    azimuth: float = 135.0  #: deg, camera about the object's z axis
    elevation: float = -25.0  #: deg
    fit: float = 1.05  #: camera distance = fit x (radius + margin) / sin(fovy / 2): the object and both hands in view
    margin: float = 0.03  #: m added to the radius over the object's vertices and the link origins (fingertips reach past them)
    dpi: int = 100


LOOK = SceneLook()
VIEW = ViewConfig()
RENDER = RenderConfig()


# ----------------------------------------------------------------------------- overrides (tools' --variant)
def parse_overrides(text: str, *classes) -> tuple[dict, ...]:
    """``"solver=cg,step_size=1e-3"`` -> one dict of field overrides per dataclass of ``classes``
    (each KEY a field of one of them -- ``ClassName.field`` where two share the name -- its value
    coerced to the field's int/float/bool/str type);
    ``"base"`` or ``""`` -> empty dicts. ValueError names the bad item and the fields allowed."""
    def type_name(f) -> str:
        return f.type if isinstance(f.type, str) else f.type.__name__

    kinds: dict[str, tuple[int, str]] = {}
    owners: dict[str, list[str]] = {}
    for i, cls in enumerate(classes):
        for f in fields(cls):
            kinds.setdefault(f.name, (i, type_name(f)))
            owners.setdefault(f.name, []).append(cls.__name__)
    out: tuple[dict, ...] = tuple({} for _ in classes)
    if text.strip() in ("", "base"):
        return out
    for item in text.split(","):
        key, _, val = (x.strip() for x in item.partition("="))
        if ("." not in key and key not in kinds) or not val:
            raise ValueError(f"{item!r} is not KEY=VALUE of a field of {'/'.join(c.__name__ for c in classes)} ({', '.join(sorted(kinds))})")
        cls_name, dot, field_name = key.rpartition(".")
        if dot:  # "ClassName.field": that class's field
            i = next((j for j, c in enumerate(classes) if c.__name__ == cls_name), None)
            f = None if i is None else next((f for f in fields(classes[i]) if f.name == field_name), None)
            if f is None:
                raise ValueError(f"{item!r} is not KEY=VALUE of a field of {'/'.join(c.__name__ for c in classes)}")
            key, typ = field_name, type_name(f)
        elif len(owners[key]) > 1:  # which one was meant cannot be told
            raise ValueError(f"{item!r}: {key} is a field of {' and '.join(owners[key])}; write {' or '.join(o + '.' + key for o in owners[key])}")
        else:
            i, typ = kinds[key]
        optional = typ.endswith("| None")
        typ = typ.removesuffix("| None").strip()
        if typ not in ("int", "float", "bool", "str"):  # tuples and the like: not one word of a KEY=VALUE list
            raise ValueError(f"{item!r}: {key} ({typ}) cannot be set from KEY=VALUE")
        if optional and val.lower() == "none":
            out[i][key] = None
            continue
        if typ == "bool" and val.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"{item!r}: {key} takes true or false")
        try:
            out[i][key] = (int(val) if typ == "int" else float(val) if typ == "float"
                           else val.lower() in ("true", "1") if typ == "bool" else val)
        except ValueError:
            raise ValueError(f"{item!r}: {key} takes a value of type {typ}" + (" or none" if optional else "")) from None
    return out


# ----------------------------------------------------------------------------- dataset config hash
#: Fields added after datasets were made, at the value that reproduces the earlier behaviour exactly:
#: :func:`hashed_config` leaves them out at that value, so that shards made before the field existed
#: keep their config hash and resume (bimanwarp.dataset); any other value enters the hash.
HASH_NEUTRAL = {
    "LiftProtocol": {"contacts": "mujoco", "collide_every": 1, "contact_gap": 0.0, "broad_phase": "explicit",
                     "hull_vertices": 64, "multiccd": False, "contact_timeconst": None,
                     "noslip_iterations": 0, "damping": "drive", "screen_substeps": 0, "screen_margin": 0.5,
                     "screen_capacity": 0.15, "engine": "mujoco_warp"},
}


def unused_fields(cfg) -> set[str]:
    """The fields of ``cfg`` that its other settings leave unread (a LiftProtocol's ``contact_gap`` under MuJoCo-Warp's
    detection every substep; the screen's margin and capacity without a screen), and ``state_sync``, ``deterministic``,
    ``hessian``, ``early_convergence``, ``kept_scratch``, ``park_unused``, ``overlap_companion`` and the screen's early start
    (``screen_early_step``, ``screen_early_move``), which change how the substeps run, not what they simulate: :func:`hashed_config` leaves them out, so that two configurations
    that run the same validator hash the same."""
    if not isinstance(cfg, LiftProtocol):
        return set()
    out = set()
    if cfg.contacts == "mujoco" and cfg.collision_period == 1:
        out.add("contact_gap")
    if cfg.engine == "mujoco_c":  # MuJoCo C detects every substep whatever it says (collision_period 1: no contact_gap either)
        out.add("collide_every")
    if cfg.screen_substeps <= 0:
        out.update(("screen_margin", "screen_capacity"))
    if cfg.screen_substeps == SCREEN_AUTO:
        # "auto" hashes as no screen (the validator before it): a screened trial's verdict is that of ``substeps``
        # (every verdict the same on 3,500 of 3,500 grasps on an H100), and a dataset resumes on either device
        out.add("screen_substeps")
    out.update(("state_sync", "deterministic", "hessian", "early_convergence", "kept_scratch", "park_unused", "overlap_companion",
                "screen_early_step", "screen_early_move"))  # how the substeps run, not what they simulate: the same physics to float32 round-off, as on another device
    return out


def hashed_config(cfg) -> dict:
    """``asdict(cfg)`` (nested dataclasses too) without the :data:`HASH_NEUTRAL` fields at their neutral values and
    without the :func:`unused_fields`."""
    neutral = {k: v for c in reversed(type(cfg).__mro__) for k, v in HASH_NEUTRAL.get(c.__name__, {}).items()}  # subclasses too
    unused = unused_fields(cfg)
    out = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if (f.name in neutral and v == neutral[f.name]) or f.name in unused:
            continue
        out[f.name] = hashed_config(v) if is_dataclass(v) and not isinstance(v, type) else v
    return out

