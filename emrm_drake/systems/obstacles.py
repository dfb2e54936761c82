"""Static obstacles: their typed description, point distance (for the planner) and their
registration as world geometry in a MultibodyPlant (for the IR-sensor distance queries).

One `Obstacle` serves the scenario YAML, the potential field and the SceneGraph, so the
planner's map and the simulated world cannot drift apart.
"""

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Box, Cylinder, Sphere
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import CoulombFriction

SHAPES = ("sphere", "box", "cylinder")
OBSTACLE_RGBA = np.array([0.55, 0.35, 0.25, 1.0])


@dataclass
class Obstacle:
    """A sphere (radius), box (size: x, y, z edge lengths) or cylinder (radius, length
    along its z axis), posed by position (m) and roll-pitch-yaw (rad) in the world."""

    name: str = ""
    shape: str = "sphere"
    radius: float = 0.0
    size: list[float] = field(default_factory=list)
    length: float = 0.0
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, where: str = "obstacles") -> None:
        """Raise ValueError naming the field (e.g. `obstacles[1].radius`) if invalid."""
        label = f"{where}.{self.name}" if self.name else where
        if not self.name:
            raise ValueError(f"{where}.name must be a non-empty string")
        if self.shape not in SHAPES:
            raise ValueError(f"{label}.shape must be one of {', '.join(SHAPES)} (got {self.shape!r})")
        _vector(f"{label}.position", self.position, 3)
        _vector(f"{label}.rpy", self.rpy, 3)
        if self.shape in ("sphere", "cylinder"):
            _positive(f"{label}.radius", self.radius)
        if self.shape == "cylinder":
            _positive(f"{label}.length", self.length)
        if self.shape == "box":
            _vector(f"{label}.size", self.size, 3)
            for k, s in enumerate(self.size):
                _positive(f"{label}.size[{k}]", s)

    @property
    def pose(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.asarray(self.rpy, float)),
                              np.asarray(self.position, float))

    def drake_shape(self):
        if self.shape == "sphere":
            return Sphere(self.radius)
        if self.shape == "box":
            return Box(*self.size)
        return Cylinder(self.radius, self.length)

    def distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance from `points` (..., 3) to the surface (negative inside) and the
        unit outward gradient (..., 3), in the world frame."""
        R, c = _frame(tuple(self.rpy), tuple(self.position))
        p = np.asarray(points, float) - c  # in the obstacle frame
        if R is not None:
            p = p @ R
        if self.shape == "sphere":
            d, g = _sphere_sdf(p, self.radius)
        elif self.shape == "box":
            d, g = _box_sdf(p, 0.5 * np.asarray(self.size, float))
        else:
            d, g = _cylinder_sdf(p, self.radius, 0.5 * self.length)
        return d, g if R is None else g @ R.T


@functools.lru_cache(maxsize=1024)
def _frame(rpy: tuple, position: tuple):
    """(R, c) of a pose, R None for an axis-aligned one (rotating by I changes no value
    but the sign of a zero); cached because the planner asks every period."""
    X = RigidTransform(RollPitchYaw(np.asarray(rpy, float)), np.asarray(position, float))
    R = X.rotation().matrix()
    return (None if np.array_equal(R, np.eye(3)) else R), X.translation()


def _vector(name, value, n):
    if (not isinstance(value, (list, tuple, np.ndarray)) or len(value) != n
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)):
        raise ValueError(f"{name} must be a list of {n} finite numbers (got {value!r})")


def _positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a number > 0 (got {value!r})")


def _sphere_sdf(p, r):
    n = np.sqrt(np.einsum("...i,...i->...", p, p))
    if n.all():
        return n - r, p / n[..., None]
    g = p / np.where(n > 0, n, 1.0)[..., None]
    g[n == 0] = (0.0, 0.0, 1.0)  # the centre: any direction, a fixed one
    return n - r, g


def _box_sdf(p, h):
    """Few whole-array operations (the planner calls this every period on a handful of
    points: the op count is the cost)."""
    q = np.abs(p) - h
    qp = np.maximum(q, 0.0)
    outside = np.sqrt((qp * qp).sum(axis=-1))
    d = outside + np.minimum(q.max(axis=-1), 0.0)
    sign = np.where(p >= 0, 1.0, -1.0)
    out = (outside > 0)[..., None]
    g_out = qp * sign / np.where(out, outside[..., None], 1.0)  # |qp sign| = outside
    g_in = np.where(np.arange(3) == q.argmax(axis=-1)[..., None], sign, 0.0)  # nearest face
    return d, np.where(out, g_out, g_in)


def _cylinder_sdf(p, r, half):
    """The radial and axial parts kept as scalar fields (the planner calls this every
    period on a handful of points: the op count is the cost)."""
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
