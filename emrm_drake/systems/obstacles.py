"""Static obstacles, one class per shape: each owns its fields and their checks, its YAML
form, its signed distance (for the planner), its Drake shape (for the SceneGraph), its
surface points (for plots) and its extent. `SHAPES` registers the classes by the name a
scenario's `shape:` gives.

One obstacle object serves the scenario YAML, the potential field and the SceneGraph, so
the planner's map and the simulated world cannot drift apart.
"""

import abc
import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import CoulombFriction

from emrm_drake.runtime.checks import Range, check_name, short
from emrm_drake.systems import field_core

OBSTACLE_RGBA = np.array([0.55, 0.35, 0.25, 1.0])
MAX_OBSTACLES = 200  # per scenario: the planner evaluates every one each period
# where an obstacle may be and how big: within 10 m of the base, 0.1 mm to 10 m
POSITION = Range(-10.0, 10.0, "m")
ANGLE = Range(-10.0, 10.0, "rad")
SIZE = Range(1e-4, 10.0, "m")
SHAPES: dict[str, type["Obstacle"]] = {}  # name -> class, in the order registered
DEFAULT_SHAPE = "sphere"  # of an entry that names none


def register_shape(name: str):
    """Class decorator: the obstacle class of `shape: name` in a scenario."""
    def register(cls):
        cls.shape = name
        SHAPES[name] = cls
        return cls
    return register


def obstacle_class(shape) -> type["Obstacle"]:
    if not isinstance(shape, str) or shape not in SHAPES:
        raise ValueError(f"shape must be one of {', '.join(SHAPES)} (got {short(shape)})")
    return SHAPES[shape]


@dataclass
class Obstacle(abc.ABC):
    """What every shape has: a name and a pose, position (m) and roll-pitch-yaw (rad) in
    the world. A shape adds its fields and the abstract methods below."""

    shape: ClassVar[str] = ""
    oriented: ClassVar[bool] = True  # whether the YAML form carries rpy
    # the compiled field's distance of this shape (`field_core._local_sdf`), or None: the
    # planner then evaluates `local_distance` (the numpy path) for every obstacle
    kernel: ClassVar[int | None] = None

    name: str = ""
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, where: str = "obstacles") -> None:
        """Raise ValueError naming the field (e.g. `obstacles.rock1.radius`) if invalid."""
        check_name(f"{where}.name", self.name)
        label = f"{where}.{self.name}"
        POSITION.check_list(f"{label}.position", self.position, (3,))
        ANGLE.check_list(f"{label}.rpy", self.rpy, (3,))
        self.check(label)

    @property
    def pose(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.asarray(self.rpy, float)),
                              np.asarray(self.position, float))

    def distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance from `points` (..., 3) to the surface (negative inside) and the
        unit outward gradient (..., 3), in the world frame."""
        R, c = _frame(tuple(self.rpy), tuple(self.position))
        p = np.asarray(points, float) - c  # in the obstacle frame
        if R is not None:
            p = p @ R
        d, g = self.local_distance(p)
        return d, g if R is None else g @ R.T

    def surface(self, resolution: int = 16) -> np.ndarray:
        """Points on the surface in the world frame (m), shaped as `local_surface`'s."""
        local = self.local_surface(resolution)
        world = local.reshape(-1, 3) @ self.pose.rotation().matrix().T + np.asarray(
            self.position, float)
        return world.reshape(local.shape)

    def kernel_params(self) -> tuple:
        """The numbers `kernel` reads (at most `field_core.MAX_PARAMS`)."""
        return ()

    def as_dict(self, digits: int | None = None) -> dict:
        """The YAML form: name, shape, position, the shape's fields, rpy (if oriented);
        numbers rounded to `digits` when given."""
        own = [f.name for f in dataclasses.fields(self)
               if f.name not in ("name", "position", "rpy")]
        d = {"name": self.name, "shape": self.shape,
             "position": _numbers(self.position, digits)}
        d.update({k: _numbers(getattr(self, k), digits) for k in own})
        if self.oriented:
            d["rpy"] = _numbers(self.rpy, digits)
        return d

    # ---- what a shape defines
    @abc.abstractmethod
    def check(self, label: str) -> None:
        """Raise ValueError naming the shape's field that is invalid (`label.radius`)."""

    @abc.abstractmethod
    def local_distance(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`distance` of points (..., 3) in the obstacle's frame."""

    @abc.abstractmethod
    def drake_shape(self):
        """The pydrake.geometry shape, in the obstacle frame."""

    @abc.abstractmethod
    def local_surface(self, resolution: int) -> np.ndarray:
        """Points (..., 3) on the surface in the obstacle frame, a grid of rows (for a
        wireframe) or stacked faces."""

    @abc.abstractmethod
    def bounding_radius(self) -> float:
        """The radius of the smallest ball about `position` holding the obstacle."""

    @classmethod
    @abc.abstractmethod
    def random(cls, name: str, rng: np.random.Generator) -> "Obstacle":
        """A random one at the origin, of the generated suite's sizes (a few mm to cm)."""

    # A shape a task family can draw (`task_family`) defines the classmethod
    # sized(name, size, rng): a random one at the origin whose characteristic size (half
    # its extent along its longest axis, about) is `size` m. None: families cannot draw it.
    sized = None


@register_shape("sphere")
@dataclass
class SphereObstacle(Obstacle):
    oriented: ClassVar[bool] = False
    kernel: ClassVar[int] = field_core.SPHERE

    radius: float = 0.0

    def kernel_params(self):
        return (self.radius,)

    def check(self, label):
        _positive(f"{label}.radius", self.radius)

    def local_distance(self, p):
        return _ball_sdf(p, self.radius)

    def drake_shape(self):
        return Sphere(self.radius)

    def local_surface(self, resolution):
        u = np.linspace(0.0, 2 * np.pi, 2 * resolution)
        v = np.linspace(0.0, np.pi, resolution)
        U, V = np.meshgrid(u, v)
        return self.radius * np.stack([np.cos(U) * np.sin(V), np.sin(U) * np.sin(V),
                                       np.cos(V)], axis=-1)

    def bounding_radius(self):
        return self.radius

    @classmethod
    def random(cls, name, rng):
        _random_rpy(rng)  # drawn and unused: every shape draws it first
        return cls(name=name, radius=float(rng.uniform(0.005, 0.010)))

    @classmethod
    def sized(cls, name, size, rng):
        return cls(name=name, radius=size)


@register_shape("box")
@dataclass
class BoxObstacle(Obstacle):
    kernel: ClassVar[int] = field_core.BOX

    size: list[float] = field(default_factory=list)  # x, y, z edge lengths

    def kernel_params(self):
        return tuple(self.size)

    def check(self, label):
        SIZE.check_list(f"{label}.size", self.size, (3,))

    def local_distance(self, p):
        """Few whole-array operations (the planner calls this every period on a handful
        of points: the op count is the cost)."""
        h = 0.5 * np.asarray(self.size, float)
        q = np.abs(p) - h
        qp = np.maximum(q, 0.0)
        outside = np.sqrt((qp * qp).sum(axis=-1))
        d = outside + np.minimum(q.max(axis=-1), 0.0)
        sign = np.where(p >= 0, 1.0, -1.0)
        out = (outside > 0)[..., None]
        g_out = qp * sign / np.where(out, outside[..., None], 1.0)  # |qp sign| = outside
        g_in = np.where(np.arange(3) == q.argmax(axis=-1)[..., None], sign, 0.0)  # nearest face
        return d, np.where(out, g_out, g_in)

    def drake_shape(self):
        return Box(*self.size)

    def local_surface(self, resolution):
        half = 0.5 * np.asarray(self.size, float)
        g = np.linspace(-1.0, 1.0, resolution)
        A, B = np.meshgrid(g, g)
        faces = []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                f = np.zeros(A.shape + (3,))
                others = [k for k in range(3) if k != axis]
                f[..., axis] = sign * half[axis]
                f[..., others[0]] = A * half[others[0]]
                f[..., others[1]] = B * half[others[1]]
                faces.append(f)
        return np.concatenate(faces, axis=0)

    def bounding_radius(self):
        return 0.5 * float(np.linalg.norm(self.size))

    @classmethod
    def random(cls, name, rng):
        rpy = _random_rpy(rng)
        return cls(name=name, size=rng.uniform(0.008, 0.020, 3).tolist(), rpy=rpy)

    @classmethod
    def sized(cls, name, size, rng):
        edges = (2 * size * rng.uniform(0.6, 1.0, 3)).tolist()
        return cls(name=name, size=edges, rpy=_random_rpy(rng))


@register_shape("cylinder")
@dataclass
class CylinderObstacle(Obstacle):
    kernel: ClassVar[int] = field_core.CYLINDER

    radius: float = 0.0
    length: float = 0.0  # along its z axis

    def kernel_params(self):
        return (self.radius, self.length)

    def check(self, label):
        _positive(f"{label}.radius", self.radius)
        _positive(f"{label}.length", self.length)

    def local_distance(self, p):
        """The radial and axial parts kept as scalar fields (the planner calls this every
        period on a handful of points: the op count is the cost)."""
        r, half = self.radius, 0.5 * self.length
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        rho = np.sqrt(x * x + y * y)
        on_axis = rho == 0
        safe = np.where(on_axis, 1.0, rho)
        ux, uy = np.where(on_axis, 1.0, x / safe), np.where(on_axis, 0.0, y / safe)
        qr, qz = rho - r, np.abs(z) - half
        out_r, out_z = np.maximum(qr, 0.0), np.maximum(qz, 0.0)
        outside = np.sqrt(out_r * out_r + out_z * out_z)
        d = outside + np.minimum(np.maximum(qr, qz), 0.0)
        out = outside > 0
        o = np.where(out, outside, 1.0)
        radial = np.where(out, out_r / o, qr > qz)  # the gradient's radial and axial weights
        axial = np.where(out, out_z / o, qr <= qz) * np.where(z >= 0, 1.0, -1.0)
        return d, np.stack([radial * ux, radial * uy, axial], axis=-1)

    def drake_shape(self):
        return Cylinder(self.radius, self.length)

    def local_surface(self, resolution):
        u = np.linspace(0.0, 2 * np.pi, 2 * resolution)
        h = np.linspace(-0.5 * self.length, 0.5 * self.length, resolution)
        U, H = np.meshgrid(u, h)
        return np.stack([self.radius * np.cos(U), self.radius * np.sin(U), H], axis=-1)

    def bounding_radius(self):
        return math.hypot(self.radius, 0.5 * self.length)

    @classmethod
    def random(cls, name, rng):
        rpy = _random_rpy(rng)
        return cls(name=name, radius=float(rng.uniform(0.003, 0.006)),
                   length=float(rng.uniform(0.020, 0.060)), rpy=rpy)

    @classmethod
    def sized(cls, name, size, rng):
        radius = size * float(rng.uniform(0.4, 0.8))
        return cls(name=name, radius=radius, length=2 * size, rpy=_random_rpy(rng))


@register_shape("capsule")
@dataclass
class CapsuleObstacle(Obstacle):
    """The points within `radius` of a segment of `length` along its z axis."""

    kernel: ClassVar[int] = field_core.CAPSULE

    radius: float = 0.0
    length: float = 0.0  # of the cylindrical part, along its z axis

    def kernel_params(self):
        return (self.radius, self.length)

    def check(self, label):
        _positive(f"{label}.radius", self.radius)
        _positive(f"{label}.length", self.length)

    def local_distance(self, p):
        half = 0.5 * self.length
        to_axis = p - np.stack([np.zeros_like(p[..., 0]), np.zeros_like(p[..., 0]),
                                np.clip(p[..., 2], -half, half)], axis=-1)
        return _ball_sdf(to_axis, self.radius)  # about the segment's nearest point

    def drake_shape(self):
        return Capsule(self.radius, self.length)

    def local_surface(self, resolution):
        """Rows of latitude from the top pole to the bottom one, each half-sphere moved
        half the length out along z."""
        u = np.linspace(0.0, 2 * np.pi, 2 * resolution)
        v = np.linspace(0.0, np.pi, resolution + resolution % 2)  # even: no row on the equator
        U, V = np.meshgrid(u, v)
        r, half = self.radius, 0.5 * self.length
        return np.stack([r * np.cos(U) * np.sin(V), r * np.sin(U) * np.sin(V),
                         r * np.cos(V) + np.where(V < 0.5 * np.pi, half, -half)], axis=-1)

    def bounding_radius(self):
        return self.radius + 0.5 * self.length

    @classmethod
    def random(cls, name, rng):
        rpy = _random_rpy(rng)
        return cls(name=name, radius=float(rng.uniform(0.003, 0.006)),
                   length=float(rng.uniform(0.010, 0.040)), rpy=rpy)

    @classmethod
    def sized(cls, name, size, rng):
        radius = size * float(rng.uniform(0.3, 0.6))  # half its extent: length / 2 + radius
        return cls(name=name, radius=radius, length=2 * (size - radius), rpy=_random_rpy(rng))


@functools.lru_cache(maxsize=1024)
def _frame(rpy: tuple, position: tuple):
    """(R, c) of a pose, R None for an axis-aligned one (rotating by I changes no value
    but the sign of a zero); cached because the planner asks every period."""
    X = RigidTransform(RollPitchYaw(np.asarray(rpy, float)), np.asarray(position, float))
    R = X.rotation().matrix()
    return (None if np.array_equal(R, np.eye(3)) else R), X.translation()


def _positive(name, value):
    """A size (a radius, a length, an edge) in SIZE's range."""
    SIZE.check(name, value)


def _numbers(value, digits):
    one = float if digits is None else (lambda v: round(float(v), digits))
    return [one(v) for v in value] if isinstance(value, (list, tuple, np.ndarray)) \
        else one(value)


def _random_rpy(rng) -> list[float]:
    return rng.uniform(-math.pi, math.pi, 3).tolist()


def _ball_sdf(p, r):
    """The signed distance of a ball of radius r about the origin, and its gradient."""
    n = np.sqrt(np.einsum("...i,...i->...", p, p))
    if n.all():
        return n - r, p / n[..., None]
    g = p / np.where(n > 0, n, 1.0)[..., None]
    g[n == 0] = (0.0, 0.0, 1.0)  # the centre: any direction, a fixed one
    return n - r, g


def add_obstacles_to_plant(plant, obstacles: list[Obstacle]) -> list:
    """Register each obstacle as world visual + collision geometry (before Finalize);
    returns the collision GeometryIds."""
    world = plant.world_body()
    ids = []
    for ob in obstacles:
        shape = ob.drake_shape()
        plant.RegisterVisualGeometry(world, ob.pose, shape, f"obstacle_{ob.name}_visual",
                                     OBSTACLE_RGBA)
        ids.append(plant.RegisterCollisionGeometry(world, ob.pose, shape, f"obstacle_{ob.name}",
                                                   CoulombFriction(0.5, 0.5)))
    return ids
