"""Task families: how the tasks of a design study are drawn (models/task_families/*.yaml).

A task is a goal pose and the obstacles around it, in world coordinates about the base:
it does not depend on the arm, so every design of a study meets the same tasks
(docs/design.md). A family says where goals lie (cylindrical coordinates about the base's
z axis), how the tool axis may point, how many obstacles of what size lie near the
straight path from `approach` (the dissertation's start tip) to the goal, and optionally a
wall with an opening or a duct the goal lies behind or at the bottom of.

Every obstacle keeps clear of the column every straight start occupies (the z axis, out
to the link's half-diagonal plus `clearance`, up to `COLUMN_HEIGHT`), so each arm starts
clear of every task. Task k of a family and seed draws from `default_rng([seed, k])`,
the same on every machine. Families load like scenarios: bounded YAML, strict types, one
line naming the field.
"""


import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emrm_drake.arm.sdf import MODELS_DIR
from emrm_drake.arm.spec import LINK_WIDTH
from emrm_drake.experiments.scenario import _wrap
from emrm_drake.experiments.scenario_file import (ScenarioError, check_types, load_typed,
                                                  locate, parse_yaml_mapping,
                                                  read_scenario_text)
from emrm_drake.runtime.checks import MAX_TEXT_LENGTH, Range, check_name

FAMILIES_DIR = MODELS_DIR / "task_families"
MAX_TASK_OBSTACLES = 20  # drawn ones, besides an opening's walls
OPENING_KINDS = ("wall", "duct")
FAMILY_SHAPES = ("sphere", "box", "cylinder")
# m: every straight start lies within this height (10 modules of 24 cm and the tool, 5 %
# long), so obstacles clear of the column below it clear every arm's start
COLUMN_HEIGHT = 2.6
COLUMN_RADIUS = LINK_WIDTH / math.sqrt(2.0)  # the 30 mm square link turned about z
DRAWS = 500  # goals tried for one task before the family is refused as too tight
MAX_TRIES = 100_000  # obstacles tried for one task (about 20 s): a hostile family's bound
DUCT_END = 0.040  # m from the goal to a duct's closed end: clear of the goal's ball


@dataclass
class GoalRegion:
    radius: list[float] = field(default_factory=lambda: [0.05, 0.30])  # m from the z axis
    azimuth: list[float] = field(default_factory=lambda: [-math.pi, math.pi])  # rad
    height: list[float] = field(default_factory=lambda: [0.25, 0.45])  # m above the base
    # rad: the tool axis from vertical, its azimuth from the goal's, and the roll about it
    tilt: list[float] = field(default_factory=lambda: [0.0, 0.6])
    heading: list[float] = field(default_factory=lambda: [-0.3, 0.3])
    roll: list[float] = field(default_factory=lambda: [-0.5, 0.5])


@dataclass
class ObstaclePlacement:
    count: list[int] = field(default_factory=lambda: [0, 1])
    # m: a sphere's radius, half a box's edges, a cylinder's radius and half its length
    size: list[float] = field(default_factory=lambda: [0.005, 0.010])
    shapes: list[str] = field(default_factory=lambda: list(FAMILY_SHAPES))
    along: list[float] = field(default_factory=lambda: [0.25, 0.75])  # of the straight path
    offset: list[float] = field(default_factory=lambda: [0.0, 0.010])  # m past its own size
    clearance: float = 0.004  # m: from the column, the goal's ball, each other


@dataclass
class Opening:
    """A wall with a square opening, or a square duct: its mouth's centre at `distance`
    from the z axis at the goal's azimuth and `goal.height`, its axis the line from
    `approach` through the mouth. The goal lies `depth` past the mouth on the axis (a duct
    is closed 40 mm behind it, DUCT_END), the tool pointing along the axis give or take `goal.tilt`;
    `goal.radius` is not drawn."""

    kinds: list[str] = field(default_factory=lambda: list(OPENING_KINDS))
    depth: list[float] = field(default_factory=lambda: [0.10, 0.40])  # m
    width: list[float] = field(default_factory=lambda: [0.06, 0.12])  # m across, inside
    distance: list[float] = field(default_factory=lambda: [0.08, 0.15])  # m
    thickness: float = 0.010  # m of every wall
    rim: float = 0.10  # m of wall around a wall's opening


@dataclass
class TaskFamily:
    name: str = "family"
    description: str = ""
    approach: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.4])  # m
    goal: GoalRegion = field(default_factory=GoalRegion)
    obstacles: ObstaclePlacement = field(default_factory=ObstaclePlacement)
    opening: Opening | None = None
    hold: float = 2.0  # s held after the planned arrival
    orientation_tolerance: float = 5.0  # deg, the goal's

    def validate(self) -> "TaskFamily":
        _wrap(lambda: check_name("name", self.name), None)
        if not (isinstance(self.description, str) and len(self.description) <= MAX_TEXT_LENGTH):
            raise ScenarioError(f"description must be a string of at most {MAX_TEXT_LENGTH} "
                                "characters")
        metre, angle = Range(0.0, 2.0, "m"), Range(-2 * math.pi, 2 * math.pi, "rad")
        _wrap(lambda: Range(-2.0, 2.0, "m").check_list("approach", self.approach, (3,)), None)
        g = self.goal
        for name, allowed in (("radius", metre), ("azimuth", angle), ("height", metre),
                              ("tilt", Range(-math.pi, math.pi, "rad")), ("heading", angle),
                              ("roll", angle)):
            _interval(f"goal.{name}", getattr(g, name), allowed)
        o = self.obstacles
        _interval("obstacles.count", o.count, Range(0, MAX_TASK_OBSTACLES, integer=True))
        _interval("obstacles.size", o.size, Range(0.001, 0.2, "m"))
        if o.size[0] <= 0.0:
            raise ScenarioError("obstacles.size must be above 0 m")
        _interval("obstacles.along", o.along, Range(0.0, 1.0))
        _interval("obstacles.offset", o.offset, Range(0.0, 0.5, "m"))
        _wrap(lambda: Range(0.0, 0.1, "m").check("obstacles.clearance", o.clearance), None)
        _choices("obstacles.shapes", o.shapes, drawable_shapes())
        if self.opening is not None:
            w = self.opening
            _choices("opening.kinds", w.kinds, OPENING_KINDS)
            _interval("opening.depth", w.depth, Range(0.02, 1.0, "m"))
            _interval("opening.width", w.width, Range(0.035, 0.5, "m"))
            _interval("opening.distance", w.distance,
                      Range(COLUMN_RADIUS + 0.01, 1.0, "m"))
            _wrap(lambda: Range(0.001, 0.1, "m").check("opening.thickness", w.thickness), None)
            _wrap(lambda: Range(0.0, 0.5, "m").check("opening.rim", w.rim), None)
        _wrap(lambda: Range(0.0, 60.0, "s").check("hold", self.hold), None)
        _wrap(lambda: Range(0.0, 180.0, "deg", open_lo=True).check(
            "orientation_tolerance", self.orientation_tolerance), None)
        return self


def _interval(name: str, values, allowed: Range) -> None:
    _wrap(lambda: allowed.check_list(name, values, (2,)), None)
    if values[0] > values[1]:
        raise ScenarioError(f"{name} must be [low, high] with low <= high (got {values})")


def drawable_shapes() -> tuple[str, ...]:
    """The shapes a family may list: those whose class has a sized form (plug-ins too)."""
    from emrm_drake.systems.obstacles import SHAPES

    return tuple(name for name, cls in SHAPES.items() if cls.sized is not None)


def _choices(name: str, values, allowed) -> None:
    if not values or len(set(values)) != len(values) or any(v not in allowed for v in values):
        raise ScenarioError(f"{name} must list one or more of {', '.join(allowed)}, each once "
                            f"(got {values})")


def family_path(name_or_path) -> Path:
    """A family file, or the committed family of that name (models/task_families)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    committed = FAMILIES_DIR / f"{name_or_path}.yaml"
    if not committed.is_file():
        raise ScenarioError(f"{name_or_path}: no such file or committed family (committed: "
                            f"{', '.join(committed_families())})")
    return committed


def committed_families() -> list[str]:
    return sorted(p.stem for p in FAMILIES_DIR.glob("*.yaml"))


def load_family(name_or_path=None, *, text: str | None = None) -> TaskFamily:
    """A task family from its file (or `text`), validated; ScenarioError in one line."""
    if text is None:
        text = read_scenario_text(family_path(name_or_path))
    data = parse_yaml_mapping(text)
    check_types(TaskFamily, data)
    try:
        family = load_typed(TaskFamily, data)
    except (RuntimeError, ValueError, TypeError, AttributeError, AssertionError):
        raise ScenarioError(locate(TaskFamily, data, "")) from None
    return family.validate()


# ------------------------------------------------------------------ drawing tasks


def _u(rng, interval) -> float:
    lo, hi = interval
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def tool_rotation(azimuth: float, tilt: float, roll: float) -> np.ndarray:
    """Rz(azimuth) Ry(tilt) Rz(roll): the tool axis `tilt` from vertical toward `azimuth`,
    turned `roll` about itself (what module 1's turn and the bends give)."""
    def rz(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    c, s = math.cos(tilt), math.sin(tilt)
    ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return rz(azimuth) @ ry @ rz(roll)


def _opening_walls(w: Opening, kind: str, mouth: np.ndarray, axis: np.ndarray,
                   depth: float, width: float) -> list[dict]:
    """Box walls of a wall opening (the wall across `axis` at `mouth`) or a duct (from
    `mouth` along `axis`, closed behind the goal)."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    from emrm_drake.systems.obstacles import SHAPES

    t = w.thickness
    side = np.cross([0.0, 0.0, 1.0], axis)
    side /= np.linalg.norm(side)
    up = np.cross(axis, side)
    R = np.column_stack([axis, side, up])  # box x along the axis, y across, z up
    rpy = RollPitchYaw(RotationMatrix(R)).vector().tolist()
    half = 0.5 * width
    boxes = []  # (along the axis, across, up: the centre from the mouth; x, y, z sizes)
    if kind == "wall":
        outer = half + w.rim
        boxes += [(0.5 * t, +0.5 * (half + outer), 0.0, t, outer - half, 2 * outer),
                  (0.5 * t, -0.5 * (half + outer), 0.0, t, outer - half, 2 * outer),
                  (0.5 * t, 0.0, +0.5 * (half + outer), t, width, outer - half),
                  (0.5 * t, 0.0, -0.5 * (half + outer), t, width, outer - half)]
    else:
        length = depth + DUCT_END
        wide = width + 2 * t
        boxes += [(0.5 * length, +(half + 0.5 * t), 0.0, length, t, wide),
                  (0.5 * length, -(half + 0.5 * t), 0.0, length, t, wide),
                  (0.5 * length, 0.0, +(half + 0.5 * t), length, width, t),
                  (0.5 * length, 0.0, -(half + 0.5 * t), length, width, t),
                  (length + 0.5 * t, 0.0, 0.0, t, wide, wide)]
    box = SHAPES["box"]
    return [box(name=f"{kind}{k + 1}", size=[sx, sy, sz],
                position=(mouth + a * axis + b * side + c * up).tolist(), rpy=rpy)
            for k, (a, b, c, sx, sy, sz) in enumerate(boxes)]


def _start_points() -> np.ndarray:
    """The z axis below COLUMN_HEIGHT and the base block's surface (5 mm apart)."""
    z = np.linspace(0.0, COLUMN_HEIGHT, int(COLUMN_HEIGHT / 0.002) + 1)
    axis = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    g = np.linspace(-0.025, 0.025, 11)
    X, Y = np.meshgrid(g, g)
    top = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, 0.015)])
    return np.vstack([axis, top])


_START_POINTS: list = []  # computed once: (points, how many of them are on the axis)


def _start_clearance(ob) -> float:
    """How far `ob` lies from every straight start: from the z axis less the link's
    half-diagonal, and from the base block's top."""
    if not _START_POINTS:
        points = _start_points()
        _START_POINTS.extend([points, int(COLUMN_HEIGHT / 0.002) + 1])
    points, n = _START_POINTS
    d = ob.distance(points)[0]
    return float(min(d[:n].min() - COLUMN_RADIUS, d[n:].min()))


def draw_task(family: TaskFamily, index: int, seed: int) -> dict:
    """Task `index` of `family` for `seed`: {"goal": {position, rpy,
    orientation_tolerance}, "obstacles": [YAML forms], "opening": kind or None}."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    from emrm_drake.experiments.scenario import BASE_TOP
    from emrm_drake.systems.obstacles import SHAPES
    from emrm_drake.systems.planner import DEFAULT_GOAL_TOLERANCE, PlannerParams

    rng = np.random.default_rng([seed, index])
    g, o, w = family.goal, family.obstacles, family.opening
    keep_off = DEFAULT_GOAL_TOLERANCE + PlannerParams().clearance_margin + o.clearance
    approach = np.asarray(family.approach, float)
    tries = 0
    for _ in range(DRAWS):
        if tries > MAX_TRIES:
            break
        azimuth, height = _u(rng, g.azimuth), _u(rng, g.height)
        walls, kind = [], None
        if w is not None:  # the opening's mouth, its axis from `approach`, the goal past it
            kind = str(rng.choice(w.kinds))
            distance, depth, width = _u(rng, w.distance), _u(rng, w.depth), _u(rng, w.width)
            mouth = np.array([distance * math.cos(azimuth), distance * math.sin(azimuth),
                              height])
            axis = mouth - approach
            if np.linalg.norm(axis[:2]) < 1e-6:  # `approach` right above or below the mouth
                continue
            axis /= np.linalg.norm(axis)
            position = mouth + depth * axis
            walls = _opening_walls(w, kind, mouth, axis, depth, width)
            tilt = math.acos(float(np.clip(axis[2], -1.0, 1.0))) + _u(rng, g.tilt)
        else:
            radius = _u(rng, g.radius)
            position = np.array([radius * math.cos(azimuth), radius * math.sin(azimuth),
                                 height])
            tilt = _u(rng, g.tilt)
        if position[2] <= BASE_TOP:
            continue
        R = tool_rotation(azimuth + _u(rng, g.heading), tilt, _u(rng, g.roll))
        placed = list(walls)
        if any(float(ob.distance(position)[0]) < keep_off
               or _start_clearance(ob) < o.clearance for ob in placed):
            continue
        wanted = int(rng.integers(o.count[0], o.count[1] + 1))
        path = position - approach
        for _ in range(100 * wanted):
            tries += 1
            if tries > MAX_TRIES:
                break
            if len(placed) - len(walls) == wanted:
                break
            name = f"obstacle{len(placed) - len(walls) + 1}"
            shape, size = str(rng.choice(o.shapes)), _u(rng, o.size)
            ob = SHAPES[shape].sized(name, size, rng)
            axis = path / max(float(np.linalg.norm(path)), 1e-9)
            v = rng.normal(size=3)
            v -= (v @ axis) * axis
            v /= np.linalg.norm(v)
            c = approach + _u(rng, o.along) * path
            ob = dataclasses.replace(ob, position=(c + v * (size + _u(rng, o.offset))).tolist())
            bound = ob.bounding_radius()
            x, y, z = ob.position
            if (z - bound < BASE_TOP or float(ob.distance(position)[0]) < keep_off
                    or any(np.linalg.norm(np.subtract(ob.position, p.position))
                           < bound + p.bounding_radius() + o.clearance for p in placed)):
                continue
            clear = (math.hypot(x, y) - bound >= COLUMN_RADIUS + o.clearance
                     and z - bound >= BASE_TOP + o.clearance)  # its ball clears: no need to look
            if not clear and _start_clearance(ob) < o.clearance:
                continue
            placed.append(ob)
        if len(placed) - len(walls) < wanted:
            continue
        rpy = RollPitchYaw(RotationMatrix(R)).vector()
        return {"goal": {"position": [round(float(v), 6) for v in position],
                         "rpy": [round(float(v), 6) for v in rpy],
                         "orientation_tolerance": family.orientation_tolerance},
                "obstacles": [ob.as_dict(digits=6) for ob in placed], "opening": kind}
    raise ScenarioError(f"{family.name}: no task {index} in {DRAWS} goals or {MAX_TRIES} "
                        "obstacles tried (the goal region and the obstacles leave no room: "
                        "loosen them)")


def draw_tasks(family: TaskFamily, count: int, seed: int) -> list[dict]:
    return [draw_task(family, k, seed) for k in range(count)]


def task_seed(index: int, seed: int) -> int:
    """Task `index`'s run seed (its perturbed arm and disturbance), the same for every
    design: the designs are compared on paired runs."""
    from emrm_drake.experiments.scenario import MAX_SEED

    return int(np.random.default_rng([seed, index, 1]).integers(1, MAX_SEED))

