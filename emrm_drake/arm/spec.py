"""The arms' parameters: the one source of truth for the SDF, the kinematics and the dynamics.

`ArmSpec` (the dissertation's EMRM) and `SerpentineSpec` (its ch. VII JPL comparator) reduce to a
`Chain` (bodies, joints, `ee_tip`) from which `arm.sdf` and `mechanics.kinematics` derive.
One EMRM module in its root frame (the previous bending axis, or the base), extension d:

    z = 0 root | z = d prismatic (slider) | z = d + 90 mm axial revolute (tube)
    z = d + 180 mm bend about y (knuckle, no length: the next module sits on its axis)

All body frames are parallel to the world at q = 0. Actuators: each geared joint adds
its rotor's reflected inertia rotor_inertia * gear_ratio^2. Values and reasons: README,
"The model".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np


GRAVITY = 9.81  # m/s^2, the magnitude of Drake's default gravity (along -z)

MAX_MODULES = 10

# Cross-section of a link (the dissertation: "each link is rectangular parallelepiped type").
LINK_WIDTH = 0.030
# The knuckle is a cylinder about y on the bending axis; its radius is also the clearance
# between a tube's top (or a slider's bottom) and the bending axis, which lets two 30 mm
# square links bend +-45 deg without touching.
KNUCKLE_RADIUS = LINK_WIDTH / 2
LEAD_SCREW_RADIUS = 0.004

COLORS = {
    "base": (0.25, 0.25, 0.28, 1.0),
    "slider": (0.35, 0.37, 0.40, 1.0),
    "tube": (0.78, 0.80, 0.82, 1.0),
    "knuckle": (0.90, 0.50, 0.10, 1.0),
    "end_effector": (0.15, 0.40, 0.85, 1.0),
    "screw": (0.60, 0.60, 0.55, 1.0),
    "cross": (0.90, 0.50, 0.10, 1.0),
    "serpentine_link": (0.55, 0.70, 0.55, 1.0),
}


# --------------------------------------------------------------------------- chain


@dataclass(frozen=True)
class Shape:
    """A solid box or cylinder in a body frame; also the body's inertia model."""

    kind: str  # "box" | "cylinder"
    size: tuple[float, ...]  # box: (x, y, z) edge lengths; cylinder: (radius, length)
    center: tuple[float, float, float]
    axis: str = "z"  # cylinder axis in the body frame: "x", "y" or "z"

    def inertia(self, mass: float) -> np.ndarray:
        """Rotational inertia (kg m^2) about the centre, as a uniform solid."""
        if self.kind == "box":
            a, b, c = self.size
            return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        r, h = self.size
        axial = 0.5 * mass * r * r
        radial = mass * (3 * r * r + h * h) / 12.0
        diag = {"x": [axial, radial, radial], "y": [radial, axial, radial],
                "z": [radial, radial, axial]}[self.axis]
        return np.diag(diag)


@dataclass(frozen=True)
class Body:
    name: str
    mass: float
    shape: Shape  # visual, collision and inertia
    color: tuple[float, float, float, float]
    extra_visuals: tuple[Shape, ...] = ()  # drawn only (e.g. the lead screw)

    @property
    def com(self) -> np.ndarray:
        return np.asarray(self.shape.center, dtype=float)

    @property
    def inertia(self) -> np.ndarray:
        """Rotational inertia about the centre of mass, in the body frame."""
        return self.shape.inertia(self.mass)


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # "prismatic" | "revolute"
    parent: str
    child: str
    origin: tuple[float, float, float]  # child frame origin in the parent frame at q = 0
    axis: tuple[float, float, float]  # unit axis, in the child (= joint) frame
    lower: float
    upper: float
    velocity: float  # rad/s or m/s
    effort: float  # N m or N
    rotor_inertia: float = 0.0  # kg m^2, the actuator's motor rotor
    gear_ratio: float = 1.0  # rad/rad (revolute) or rad/m (prismatic: 2 pi / screw lead)

    @property
    def reflected_inertia(self) -> float:
        """rotor_inertia * gear_ratio^2 (kg m^2 or kg): what Drake adds to M's diagonal."""
        return self.rotor_inertia * self.gear_ratio ** 2


def _per_joint(attribute: str, doc: str) -> property:
    """A Chain property: one value of every joint, in joint order, as an array."""
    return property(lambda self: np.array([getattr(j, attribute) for j in self.joints]),
                    doc=f"(n,) {doc}")


@dataclass(frozen=True)
class Chain:
    """A serial chain: bodies[0] is welded to the world, joints[i] moves bodies[i + 1]."""

    name: str
    bodies: tuple[Body, ...]
    joints: tuple[Joint, ...]
    tip_offset: tuple[float, float, float]  # `ee_tip` in the last body's frame

    @property
    def num_dof(self) -> int:
        return len(self.joints)

    @property
    def joint_origins_world(self) -> np.ndarray:
        """(n, 3) joint frame origins in the world at q = 0."""
        return np.cumsum([j.origin for j in self.joints], axis=0)

    @property
    def tip_world(self) -> np.ndarray:
        """`ee_tip` origin in the world at q = 0."""
        return self.joint_origins_world[-1] + np.asarray(self.tip_offset)

    lower_limits = _per_joint("lower", "position lower limits (m or rad)")
    upper_limits = _per_joint("upper", "position upper limits (m or rad)")
    velocity_limits = _per_joint("velocity", "velocity limits (m/s or rad/s)")
    effort_limits = _per_joint("effort", "effort limits (N or N m)")
    reflected_inertias = _per_joint("reflected_inertia", "rotor_inertia * gear_ratio^2")


# --------------------------------------------------------------------------- EMRM


@dataclass(frozen=True)
class ModuleSpec:
    """One 3-DOF link module (dissertation Fig. 2): lengths in m, masses in kg.

    Masses are our choice (the dissertation gives none): an aluminium 30 mm square section with
    its motor, ball screw and gears inside, a few hundred grams per body.
    """

    lower_length: float = 0.090  # module root to the axial joint (slider body)
    upper_length: float = 0.090  # axial joint to the bending axis (tube body)
    lower_mass: float = 0.30  # slider: ball screw, linear guides, extension motor
    upper_mass: float = 0.25  # tube: spur-gear set and axial motor
    knuckle_mass: float = 0.15  # bevel-gear set and bending motor

    @property
    def length(self) -> float:
        return self.lower_length + self.upper_length


@dataclass(frozen=True)
class EndEffectorSpec:
    length: float = 0.040  # from the wrist axes to `ee_tip`
    mass: float = 0.05
    width: float = 0.016


def cached_on(obj, key: str, factory):
    """`factory()` computed once per (frozen) object and kept in its __dict__: hashing a
    whole spec or chain for an lru_cache costs more than a small arm's kinematics."""
    try:
        return obj.__dict__[key]
    except KeyError:
        value = obj.__dict__[key] = factory()
        return value


def _check_range(owner: str, name: str, value, lo, hi) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{owner}.{name} must be an integer in {lo}..{hi} (got {value!r})")


def _check_positive(owner: str, name: str, value: float, minimum: float = 0.0) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > minimum):
        raise ValueError(f"{owner}.{name} must be a number > {minimum:g} (got {value!r})")


def _scaled(obj, rng: np.random.Generator, fraction: float, names: tuple[str, ...]):
    factors = rng.uniform(1.0 - fraction, 1.0 + fraction, size=len(names))
    return dataclasses.replace(obj, **{n: getattr(obj, n) * f for n, f in zip(names, factors)})


class _Arm:
    """What every arm spec shares: its chain (cached) and what follows from it."""

    @property
    def num_dof(self) -> int:
        return self.chain().num_dof


@dataclass(frozen=True)
class ArmSpec(_Arm):
    """The EMRM: `modules` 3-DOF modules plus, optionally, the end-effector revolute.

    `ArmSpec()` is the dissertation's arm (2 modules, 7 DOF). `ArmSpec(modules=1,
    end_effector=None)` is the single 3-DOF link of the dissertation's eq. 77.
    `module_specs` defaults to `modules` nominal modules; `perturbed` fills it with
    per-module values.
    """

    modules: int = 2
    end_effector: EndEffectorSpec | None = EndEffectorSpec()
    module_specs: tuple[ModuleSpec, ...] = ()
    extension_range: tuple[float, float] = (0.0, 0.030)  # m: link 180 to 210 mm
    rotation_range: tuple[float, float] = (-math.pi, math.pi)  # rad
    bend_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)  # rad
    ee_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)  # rad, our choice
    velocity_limit: float = math.pi / 4  # rad/s or m/s, every joint (dissertation eq. 29)
    extension_effort: float = 40.0  # N
    rotation_effort: float = 5.0  # N m
    bend_effort: float = 10.0  # N m
    ee_effort: float = 2.0  # N m
    # Actuators (README, "The model"): a 16 mm DC-motor class rotor, geared.
    rotor_inertia: float = 1.0e-7  # kg m^2, every joint's motor
    extension_gear_ratio: float = 2 * math.pi / 0.002  # rad/m: a 2 mm-lead ball screw
    rotation_gear_ratio: float = 300.0  # spur-gear train and gearhead
    bend_gear_ratio: float = 300.0  # bevel-gear set and gearhead
    ee_gear_ratio: float = 200.0

    def __post_init__(self):
        _check_range("ArmSpec", "modules", self.modules, 1, MAX_MODULES)
        if not self.module_specs:
            object.__setattr__(self, "module_specs", (ModuleSpec(),) * self.modules)
        else:
            object.__setattr__(self, "module_specs", tuple(self.module_specs))
        if len(self.module_specs) != self.modules:
            raise ValueError(
                f"ArmSpec.module_specs must hold `modules` = {self.modules} entries "
                f"(got {len(self.module_specs)})")
        for i, m in enumerate(self.module_specs):
            for name in ("lower_length", "upper_length"):
                _check_positive("ModuleSpec", f"{name} (module {i + 1})", getattr(m, name),
                                KNUCKLE_RADIUS)
            for name in ("lower_mass", "upper_mass", "knuckle_mass"):
                _check_positive("ModuleSpec", f"{name} (module {i + 1})", getattr(m, name))
        if self.end_effector is not None:
            _check_positive("EndEffectorSpec", "length", self.end_effector.length, KNUCKLE_RADIUS)
            _check_positive("EndEffectorSpec", "mass", self.end_effector.mass)
        lo, hi = self.extension_range
        if not 0.0 <= lo < hi:
            raise ValueError(f"ArmSpec.extension_range must satisfy 0 <= lower < upper (got {lo}, {hi})")

    @property
    def nominal_length(self) -> float:
        """Straight length from the base to `ee_tip` at q = 0 (m)."""
        ee = self.end_effector.length if self.end_effector is not None else 0.0
        return sum(m.length for m in self.module_specs) + ee

    @property
    def max_length(self) -> float:
        return self.nominal_length + self.modules * self.extension_range[1]

    def perturbed(self, fraction: float, rng: np.random.Generator) -> "ArmSpec":
        """This arm with every length and mass scaled by an independent factor.

        Factors are uniform in [1 - fraction, 1 + fraction], drawn from `rng` in a fixed
        order (module by module: lower/upper length, slider/tube/knuckle mass; then the
        end-effector's length and mass), so the same seed gives the same arm. Inertias
        follow because they are derived from the scaled shapes and masses. For the dissertation's
        two-module arm these are 5 lengths and 7 masses: the dissertation counts 14 parameters
        because its knuckles have a length; ours sit on the bending axis (module docstring).
        """
        if not (isinstance(fraction, (int, float)) and 0.0 <= fraction <= 0.5):
            raise ValueError(f"perturbed: fraction must be in [0, 0.5] (got {fraction!r})")
        if not isinstance(rng, np.random.Generator):
            raise TypeError("perturbed: rng must be a numpy.random.Generator, "
                            "e.g. numpy.random.default_rng(seed)")
        names = ("lower_length", "upper_length", "lower_mass", "upper_mass", "knuckle_mass")
        modules = tuple(_scaled(m, rng, fraction, names) for m in self.module_specs)
        ee = self.end_effector
        if ee is not None:
            ee = _scaled(ee, rng, fraction, ("length", "mass"))
        return dataclasses.replace(self, module_specs=modules, end_effector=ee)

    def chain(self) -> Chain:
        return cached_on(self, "_chain", lambda: _emrm_chain(self))


def _base_body() -> Body:
    c = KNUCKLE_RADIUS
    return Body("base", 1.0, Shape("box", (0.050, 0.050, 2 * c), (0.0, 0.0, 0.0)), COLORS["base"],
                extra_visuals=(_lead_screw(),))


def _lead_screw() -> Shape:
    """Drawn on a module's parent so the extension gap shows a screw, not empty space."""
    c = KNUCKLE_RADIUS
    return Shape("cylinder", (LEAD_SCREW_RADIUS, 0.030), (0.0, 0.0, c + 0.015))


def _end_effector(spec: EndEffectorSpec, name="end_effector") -> Body:
    c = KNUCKLE_RADIUS
    length = spec.length - c
    return Body(name, spec.mass,
                Shape("box", (spec.width, spec.width, length), (0.0, 0.0, c + length / 2)),
                COLORS["end_effector"])


def _emrm_chain(spec: ArmSpec) -> Chain:
    c, w = KNUCKLE_RADIUS, LINK_WIDTH
    bodies = [_base_body()]
    joints = []
    parent = "base"
    vmax = spec.velocity_limit
    for i, m in enumerate(spec.module_specs, start=1):
        slider, tube, knuckle = f"module{i}_slider", f"module{i}_tube", f"module{i}_knuckle"
        a = m.lower_length - c  # slider box: z in [c, lower_length]
        b = m.upper_length - c  # tube box: z in [0, upper_length - c]
        bodies += [
            Body(slider, m.lower_mass, Shape("box", (w, w, a), (0.0, 0.0, c + a / 2)),
                 COLORS["slider"]),
            Body(tube, m.upper_mass, Shape("box", (w, w, b), (0.0, 0.0, b / 2)), COLORS["tube"]),
            Body(knuckle, m.knuckle_mass, Shape("cylinder", (c, w), (0.0, 0.0, 0.0), axis="y"),
                 COLORS["knuckle"],
                 extra_visuals=(_lead_screw(),) if (i < spec.modules) else ()),
        ]
        joints += [
            Joint(f"module{i}_extension", "prismatic", parent, slider, (0.0, 0.0, 0.0),
                  (0.0, 0.0, 1.0), *spec.extension_range, vmax, spec.extension_effort,
                  spec.rotor_inertia, spec.extension_gear_ratio),
            Joint(f"module{i}_rotation", "revolute", slider, tube, (0.0, 0.0, m.lower_length),
                  (0.0, 0.0, 1.0), *spec.rotation_range, vmax, spec.rotation_effort,
                  spec.rotor_inertia, spec.rotation_gear_ratio),
            Joint(f"module{i}_bend", "revolute", tube, knuckle, (0.0, 0.0, m.upper_length),
                  (0.0, 1.0, 0.0), *spec.bend_range, vmax, spec.bend_effort,
                  spec.rotor_inertia, spec.bend_gear_ratio),
        ]
        parent = knuckle
    tip = (0.0, 0.0, 0.0)
    if spec.end_effector is not None:
        bodies.append(_end_effector(spec.end_effector))
        joints.append(Joint("end_effector_rotation", "revolute", parent, "end_effector",
                            (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), *spec.ee_range, vmax,
                            spec.ee_effort, spec.rotor_inertia, spec.ee_gear_ratio))
        tip = (0.0, 0.0, spec.end_effector.length)
    return Chain("emrm", tuple(bodies), tuple(joints), tip)


# --------------------------------------------------------------------------- JPL


@dataclass(frozen=True)
class SerpentineSpec(_Arm):
    """The JPL serpentine comparator (dissertation ch. VII, its ref. [101]).

    `links` fixed-length links, each on a two-axis joint at its root (pitch about y, then
    yaw about x, intersecting: a universal joint), plus the same end-effector revolute and
    end-effector as the EMRM: 3 links give 7 DOF. The dissertation gives no JPL joint ranges; we
    use +-45 deg, the EMRM's bending range.
    """

    links: int = 3
    link_length: float = 0.180  # the EMRM's nominal module length
    link_mass: float = 0.55
    cross_mass: float = 0.15  # the universal-joint cross
    joint_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)
    end_effector: EndEffectorSpec | None = EndEffectorSpec()
    ee_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)
    velocity_limit: float = math.pi / 4
    effort: float = 10.0
    ee_effort: float = 2.0
    rotor_inertia: float = 1.0e-7  # kg m^2: the EMRM's actuators, for a fair comparison
    gear_ratio: float = 300.0
    ee_gear_ratio: float = 200.0

    def __post_init__(self):
        _check_range("SerpentineSpec", "links", self.links, 1, MAX_MODULES)
        _check_positive("SerpentineSpec", "link_length", self.link_length, 2 * KNUCKLE_RADIUS)

    @property
    def nominal_length(self) -> float:
        ee = self.end_effector.length if self.end_effector is not None else 0.0
        return self.links * self.link_length + ee

    def chain(self) -> Chain:
        return cached_on(self, "_chain", lambda: _serpentine_chain(self))


def _serpentine_chain(spec: SerpentineSpec) -> Chain:
    c, w = KNUCKLE_RADIUS, LINK_WIDTH
    base = Body("base", 1.0, Shape("box", (0.050, 0.050, 2 * c), (0.0, 0.0, 0.0)), COLORS["base"])
    bodies, joints = [base], []
    parent, origin = "base", (0.0, 0.0, 0.0)
    for i in range(1, spec.links + 1):
        cross, link = f"link{i}_cross", f"link{i}"
        length = spec.link_length - 2 * c
        bodies += [
            Body(cross, spec.cross_mass, Shape("cylinder", (c, w), (0.0, 0.0, 0.0), axis="y"),
                 COLORS["cross"]),
            Body(link, spec.link_mass, Shape("box", (w, w, length), (0.0, 0.0, c + length / 2)),
                 COLORS["serpentine_link"]),
        ]
        joints += [
            Joint(f"link{i}_pitch", "revolute", parent, cross, origin, (0.0, 1.0, 0.0),
                  *spec.joint_range, spec.velocity_limit, spec.effort, spec.rotor_inertia,
                  spec.gear_ratio),
            Joint(f"link{i}_yaw", "revolute", cross, link, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0),
                  *spec.joint_range, spec.velocity_limit, spec.effort, spec.rotor_inertia,
                  spec.gear_ratio),
        ]
        parent, origin = link, (0.0, 0.0, spec.link_length)
    tip = origin
    if spec.end_effector is not None:
        bodies.append(_end_effector(spec.end_effector))
        joints.append(Joint("end_effector_rotation", "revolute", parent, "end_effector", origin,
                            (1.0, 0.0, 0.0), *spec.ee_range, spec.velocity_limit,
                            spec.ee_effort, spec.rotor_inertia, spec.ee_gear_ratio))
        tip = (0.0, 0.0, spec.end_effector.length)
    return Chain("jpl_serpentine", tuple(bodies), tuple(joints), tip)


def as_chain(spec) -> Chain:
    """Accept an ArmSpec, a SerpentineSpec or a Chain."""
    if isinstance(spec, Chain):
        return spec
    try:
        return spec.chain()
    except AttributeError:
        raise TypeError(f"expected ArmSpec, SerpentineSpec or Chain, got {type(spec).__name__}")
