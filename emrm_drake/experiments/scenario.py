"""The scenario: one typed description of every experiment, in the style of the MIT
manipulation course's scenario files. The case study gives a goal, reached through the
planner and the OCA-IK; the single-link benchmark a joint-space sinusoid (`joint_sine`).
The nested blocks are the systems' own parameter dataclasses (the planner's, the IK's,
each obstacle shape's, each controller's under `control`).

`load_scenario` reads a file through `scenario_file` (bounded YAML, strict typed loading,
one-line errors naming the field) and `Scenario.validate` checks every range; checks that
need the built arm (an obstacle overlapping it at the start) are in
`case_study.check_geometry`. This module holds no Drake systems.
"""
import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emrm_drake.arm.sdf import MODELS_DIR
from emrm_drake.arm.spec import (GRAVITY, KNUCKLE_RADIUS, LINK_WIDTH, MAX_MODULES, ArmSpec,
                                  ModuleSpec)
from emrm_drake.systems.controllers import (DEFAULT_CONTROL_PERIOD, DISSERTATION,
                                            controller_names,
                                            controllers)
from emrm_drake.systems.disturbances import PROFILES, check_profile
from emrm_drake.systems.drake_planning import PLANNINGS
from emrm_drake.systems.obstacles import (ANGLE, DEFAULT_SHAPE, MAX_OBSTACLES, POSITION, SIZE,
                                          Obstacle, obstacle_class)
from emrm_drake.systems.oca_ik import DEFAULT_SENSOR_RANGE, OcaIkParams
from emrm_drake.systems.planner import DEFAULT_GOAL_TOLERANCE, PlannerParams
from emrm_drake.runtime.checks import (MAX_TEXT_LENGTH, Range, check_name, is_number,
                                       short)
from emrm_drake.experiments.scenario_file import (ScenarioError, check_types, load_typed,
                                                  locate,
                                                  parse_yaml_mapping, read_scenario_text,
                                                  set_field)

SCENARIOS_DIR = MODELS_DIR / "scenarios"
MAX_DURATION = 600.0  # s: the longest run any scenario, flag or sweep may ask for
INFORMATION = ("sensed", "nominal")  # what the planners know (Scenario.information)
MAX_SEED = 2 ** 31 - 1  # numpy's seeds, as every command takes them
MAX_EE_EFFORT = 100.0  # N m: fifty times the arm's own, far past any load here
BASE_TOP = KNUCKLE_RADIUS  # m: the base block spans z in [-15, 15] mm
MIN_STEP = 5e-5  # s: the shortest plant step, control period or disturbance hold (20 kHz)
MAX_STEPS = 1_000_000  # plant steps, control ticks or disturbance draws a run may take
EFFORT_BOUND = Range(0.0, 1e4, "N or N m")  # a declared force bound or switching gain
# m, a module's root-to-bend length: its slider and tube each longer than the knuckle's
# radius, at most a metre
LINK_LENGTH = Range(2 * KNUCKLE_RADIUS, 1.0, "m", open_lo=True)
MAX_STROKE = 0.1  # m, an extension's travel
GOAL_POSITION = Range(-10.0, 10.0, "m")
GOAL_ANGLE = Range(-10.0, 10.0, "rad")
# the one input in degrees, not SI: a person writes it, and reads a tolerance in degrees
GOAL_ORIENTATION_TOLERANCE = Range(0.0, 180.0, "deg", open_lo=True)
GOAL_HOLD = Range(0.0, 60.0, "s")
TASK_TIMEOUT = Range(0.0, MAX_DURATION, "s", open_lo=True)
MAX_TASKS = 32  # goals in one task sequence: each costs its metrics and its replay marker
SINE_PERIOD = Range(0.1, MAX_DURATION, "s")
# every scalar top-level number and its range
SCENARIO_RANGES = {
    "lift_margin": Range(0.0, 10.0), "ee_effort": Range(0.0, MAX_EE_EFFORT, "N m"),
    "uncertainty": Range(0.0, 0.5), "seed": Range(0, MAX_SEED, integer=True),
    "disturbance_hold": Range(MIN_STEP, 1.0, "s"), "disturbance_scale": Range(0.0, 100.0),
    "duration": Range(0.0, MAX_DURATION, "s", open_lo=True),
    "sensor_range": Range(0.0, 1.0, "m", open_lo=True),
    "goal_tolerance": Range(1e-4, 0.1, "m"), "time_step": Range(MIN_STEP, 0.01, "s"),
    "sliding_slope": Range(0.0, 1e5, "1/s", open_lo=True)}
CONTROL_RANGES = {
    "period": Range(MIN_STEP, 0.01, "s"), "gain_margin": Range(1.0, 100.0),
    "boundary_layer_factor": Range(1.0, 100.0)}


@dataclass
class Goal:
    """Where the tip must go, and what counts as holding it there (`case_study.outcome`):
    the position within `goal_tolerance` and, when `orientation_tolerance` is given, the
    orientation within it, for at least the last `hold` seconds of the run."""

    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.4])  # m
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # rad, Drake's RollPitchYaw
    # deg (the only input not in SI, as a person writes it); None: the position alone
    orientation_tolerance: float | None = None
    hold: float = 0.5  # s: the shortest hold at the end of the run that counts

    @property
    def orientation_tolerance_rad(self) -> float | None:
        """`orientation_tolerance` in rad, the unit the code computes in."""
        t = self.orientation_tolerance
        return None if t is None else math.radians(t)


@dataclass
class Task(Goal):
    """One goal of a task sequence (`Scenario.tasks`): the run moves on to the next task
    once this one has been held for `hold` s (position, and orientation when it has a
    tolerance), or once `timeout` s have passed since it began (None: no limit). The last
    task stays in force to the end of the run, where it is judged as a `Goal` is."""

    timeout: float | None = None  # s


@dataclass
class JointSine:
    """The single-link benchmark's reference (the dissertation's Fig. 15 is only a picture):
    q_d,j(t) = c_j - A_j cos(2 pi t / period), at rest at t = 0 and reversing every half
    period. c_j is the middle of joint j's range, A_j the smaller of a third of the range
    and 95 % of the velocity limit / (2 pi / period), both from the spec. The arm starts
    at rest at c (unless `start_q` says otherwise), A_j away from q_d(0) = c - A."""

    period: float = 2.5  # s

    def center_and_amplitude(self, spec) -> tuple[np.ndarray, np.ndarray]:
        chain = spec.chain()
        lo, hi, vmax = chain.lower_limits, chain.upper_limits, chain.velocity_limits
        omega = 2.0 * math.pi / self.period
        return 0.5 * (lo + hi), np.minimum((hi - lo) / 3.0, 0.95 * vmax / omega)

    def values(self, t, center, amplitude):
        """q_d, v_d, a_d at times t, shape t.shape + (n,)."""
        w = 2.0 * math.pi / self.period
        wt = w * np.asarray(t, dtype=float)[..., None]
        return (center - amplitude * np.cos(wt), amplitude * w * np.sin(wt),
                amplitude * w * w * np.cos(wt))


@dataclass
class SwitchingDesign:
    """The switching controllers' shared design (`control_design`): the dissertation uses
    one switching gain for SMC's K_r and BELBIC-SMC's K_m."""

    period: float = DEFAULT_CONTROL_PERIOD  # s, every controller's
    # K_r = K_m per joint (N or N m): one value for all, one per joint, or empty for the
    # design rule gain_margin (D + uncertainty F) of control_design
    switching_gain: list[float] = field(default_factory=list)
    # phi of sat(s / phi) per joint (m/s or rad/s), smc-boundary's layer and the one
    # BELBIC-SMC's learning starts from; empty: boundary_layer_factor h K / M0_jj
    boundary_layer: list[float] = field(default_factory=list)
    gain_margin: float = 1.5
    boundary_layer_factor: float = 2.0


# `control`: the shared fields above and one block per registered controller that has
# parameters of its own (`control.<key>`: `control.belbic_smc`, `control.computed_torque`)
ControlParams = dataclasses.make_dataclass(
    "ControlParams",
    [(c.key(), c.Params, field(default_factory=c.Params))
     for c in controllers().values() if c.Params is not None],
    bases=(SwitchingDesign,),
    namespace={"__module__": __name__,
               "__doc__": "The controllers' settings: the shared switching design and each "
                          "controller's own block, `control.<key>`."})
# an old field -> its new place (refused with a pointer)
RENAMED = {old: new for c in controllers().values() for old, new in c.renamed.items()}


@dataclass
class Scenario:
    name: str = "scenario"
    description: str = ""  # one line for `emrm scenarios` and the replay's page
    modules: int = 2
    end_effector: bool = True
    # m, [shortest, longest] of every module's root-to-bend length: its links' length
    # (split evenly between slider and tube) and the extension's stroke (the difference);
    # empty: the dissertation's 180-210 mm
    link_length: list[float] = field(default_factory=list)
    # every actuator's effort is at least lift_margin x the largest static load of its kind
    # (extensions: the moving bodies' weight; bends and axial joints: the gravity torque of
    # the arm beyond module 1's bend held horizontal, fully extended); 0: the spec's
    # constants. Long arms need it to lift and hold themselves.
    lift_margin: float = 0.0
    # N m, the end-effector joint's effort limit; 0: the spec's (ArmSpec.ee_effort). It
    # carries no static load, so lift_margin leaves it, but eq. 79's bound for it passes
    # 2 N m at t = 4 s (docs/planning.md, the confined duct)
    ee_effort: float = 0.0
    uncertainty: float = 0.05  # fraction of every length and mass
    seed: int = 1
    start_q: list[float] = field(default_factory=list)  # empty: zero (joint_sine: its centre)
    goal: Goal = field(default_factory=Goal)
    # a task sequence instead of `goal` (not both): visited in order (`Task`); after
    # `validate`, `goal` is the first task's goal
    tasks: list[Task] = field(default_factory=list)
    joint_sine: JointSine | None = None  # a joint-space reference instead of the planner
    obstacles: list[Obstacle] = field(default_factory=list)
    disturbance: str = "eq79"
    # s: how long each rand(0, 1) of eq. 79 is held. The dissertation does not say; the default is
    # the control period. 0.1 s, Simulink's Uniform Random Number default, changed no
    # conclusion here.
    disturbance_hold: float = 0.001
    disturbance_scale: float = 1.0
    # per joint, a declared bound on the applied disturbance for the gain design (N or
    # N m); empty: the profile's own bound over the run (eq. 79 at rand = 1)
    disturbance_bound: list[float] = field(default_factory=list)
    controller: str = DISSERTATION
    # how the joint reference is made: the dissertation's potential-field planner + OCA-IK, or
    # Drake's tools as the yardstick (systems/drake_planning.py, docs/planning.md)
    planning: str = "potential-field"
    # what every way of planning knows of the world (docs/planning.md, "Equal
    # information"): "sensed", the distances the station's query object gives on the true
    # arm (the IR sensors; Drake's planners get the true arm as their model); "nominal",
    # the nominal arm and the obstacle map (the OCA-IK's distances computed on the nominal
    # arm at the measured joints)
    information: str = "sensed"
    duration: float = 2.0  # s
    sensor_range: float = DEFAULT_SENSOR_RANGE  # m, the IR sensors
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE  # m, the goal surface
    time_step: float = 1e-3  # s, the simulated plant
    sliding_slope: float = 10.0  # 1/s
    planner: PlannerParams = field(default_factory=PlannerParams)
    ik: OcaIkParams = field(default_factory=OcaIkParams)
    control: ControlParams = field(default_factory=ControlParams)

    def spec(self) -> ArmSpec:
        """The nominal arm (the controllers' model; the simulated arm is its perturbation)."""
        arm = ArmSpec(modules=self.modules,
                      end_effector=ArmSpec().end_effector if self.end_effector else None)
        if self.link_length:
            lo, hi = self.link_length
            module = dataclasses.replace(ModuleSpec(), lower_length=lo / 2, upper_length=lo / 2)
            arm = dataclasses.replace(arm, module_specs=(module,) * self.modules,
                                      extension_range=(0.0, hi - lo))
        if self.lift_margin > 0:
            weight, torque = static_loads(arm)
            m = self.lift_margin
            arm = dataclasses.replace(
                arm, extension_effort=max(arm.extension_effort, m * weight),
                bend_effort=max(arm.bend_effort, m * torque),
                rotation_effort=max(arm.rotation_effort, m * torque))
        if self.ee_effort > 0:
            arm = dataclasses.replace(arm, ee_effort=self.ee_effort)
        return arm

    def q0(self) -> np.ndarray:
        if self.start_q:
            return np.asarray(self.start_q, float)
        if self.joint_sine is not None:
            return self.joint_sine.center_and_amplitude(self.spec())[0]
        return np.zeros(self.spec().num_dof)

    def task_list(self) -> list[Task]:
        """The goals the run visits: `tasks`, or `goal` as the one task."""
        if self.tasks:
            return list(self.tasks)
        return [Task(**dataclasses.asdict(self.goal))]

    def task_label(self, k: int) -> str:
        """How errors name task k: `goal` for a single goal, `tasks[k]` in a sequence."""
        return f"tasks[{k}]" if self.tasks else "goal"

    def validate(self) -> "Scenario":
        """Every field in its range (one ScenarioError naming the field and the range),
        and what they cost together bounded: at most MAX_STEPS plant steps or control
        ticks, at most MAX_OBSTACLES obstacles (docs/case_study.md, "Scenarios")."""
        _wrap(lambda: check_name("name", self.name), None)
        _check(isinstance(self.description, str) and len(self.description) <= MAX_TEXT_LENGTH,
               "description", f"a string of at most {MAX_TEXT_LENGTH} characters",
               self.description)
        _check(1 <= self.modules <= MAX_MODULES, "modules", f"an integer in 1..{MAX_MODULES}",
               self.modules)
        _ranges(self, SCENARIO_RANGES, "")
        _wrap(lambda: LINK_LENGTH.check_list("link_length", self.link_length, (0, 2)), None)
        if self.link_length:
            lo, hi = self.link_length
            _check(0.0 < hi - lo <= MAX_STROKE, "link_length", "[shortest, longest] with a "
                   f"stroke (longest - shortest) in (0, {MAX_STROKE * 1e3:g}] mm",
                   self.link_length)
        _check(self.ee_effort == 0 or self.end_effector, "ee_effort",
               "0 on an arm without an end-effector", self.ee_effort)
        spec = self.spec()
        chain = spec.chain()
        n = chain.num_dof
        if self.start_q:
            _check(len(self.start_q) == n, "start_q", f"a list of {n} joint values",
                   self.start_q)
            for k, (v, j) in enumerate(zip(self.start_q, chain.joints)):
                _check(is_number(v) and j.lower <= v <= j.upper, f"start_q[{k}]",
                       f"within {j.name}'s range [{j.lower:g}, {j.upper:g}]", v)
        _check(len(self.tasks) <= MAX_TASKS, "tasks", f"a list of 1 to {MAX_TASKS} tasks",
               f"{len(self.tasks)} tasks")
        for k, task in enumerate(self.task_list()):
            _check_task(task, self.task_label(k))
        if self.tasks:
            self.goal = Goal(**{f.name: getattr(self.tasks[0], f.name)
                                for f in dataclasses.fields(Goal)})
        if self.joint_sine is not None:
            _wrap(lambda: SINE_PERIOD.check("joint_sine.period", self.joint_sine.period), None)
        _check(len(self.obstacles) <= MAX_OBSTACLES, "obstacles",
               f"a list of at most {MAX_OBSTACLES} obstacles", f"{len(self.obstacles)}")
        names = set()
        for k, ob in enumerate(self.obstacles):
            _wrap(ob.validate, "obstacles")
            if ob.name in names:
                raise ScenarioError(f"obstacles[{k}].name {ob.name!r} is used twice")
            names.add(ob.name)
        if self.joint_sine is None:
            self._check_goal(spec)
        _check(self.disturbance in PROFILES, "disturbance", f"one of {', '.join(PROFILES)}",
               self.disturbance)
        try:
            check_profile(self.disturbance, n)
        except ValueError as e:
            raise ScenarioError(f"disturbance: {e}") from None
        _check(self.controller in controller_names(), "controller",
               f"one of {', '.join(controller_names())}", self.controller)
        _check(self.planning in PLANNINGS, "planning", f"one of {', '.join(PLANNINGS)}",
               self.planning)
        _check(self.information in INFORMATION, "information",
               f"one of {', '.join(INFORMATION)}", self.information)
        _per_joint("disturbance_bound", self.disturbance_bound, n, EFFORT_BOUND)
        _wrap(self.planner.validate, "planner")
        _wrap(self.ik.validate, "ik")
        _check(self.ik.surface_of_influence <= self.sensor_range, "ik.surface_of_influence",
               f"at most sensor_range = {self.sensor_range:g} m (the sensors see no farther)",
               self.ik.surface_of_influence)
        c = self.control
        _ranges(c, CONTROL_RANGES, "control.")
        # e_{k+1} ~ (1 - slope h) e_k on the sampled surface: past 1 / h it overshoots
        _check(self.sliding_slope * c.period <= 1.0, "sliding_slope",
               f"a number in (0, {1.0 / c.period:g}] 1/s (at most 1 / control.period)",
               self.sliding_slope)
        for name, period in (("time_step", self.time_step), ("control.period", c.period),
                             ("disturbance_hold", self.disturbance_hold)):
            steps = self.duration / period
            _check(steps <= MAX_STEPS, name, f"at least duration / {MAX_STEPS} = "
                   f"{self.duration / MAX_STEPS:g} s for this duration (at most {MAX_STEPS} "
                   "steps a run)", period)
        _per_joint("control.switching_gain", c.switching_gain, n, EFFORT_BOUND, open_lo=True)
        _per_joint("control.boundary_layer", c.boundary_layer, n,
                   Range(0.0, 1e3, "m/s or rad/s", open_lo=True))
        for plugin in controllers().values():
            params = getattr(c, plugin.key(), None)
            if hasattr(params, "validate"):
                _wrap(params.validate, f"control.{plugin.key()}")
        return self


    def _check_goal(self, spec) -> None:
        for k, task in enumerate(self.task_list()):
            reason = goal_refusal(spec, self.obstacles, task.position)
            if reason is not None:
                raise ScenarioError(f"{self.task_label(k)}.position {reason}")


def goal_refusal(spec, obstacles, position, *, reach: bool = False) -> str | None:
    """Why the arm `spec` cannot take a goal at `position` (m), as the end of a sentence
    that begins with the field's name, or None: below the base's top, inside module 1
    (which only extends and turns about z), inside an obstacle and, with `reach`, beyond
    the arm's fully extended length (the scenario checks reach once the arm is built,
    `case_study.check_geometry`; `emrm live` checks it at every new goal)."""
    p = np.asarray(position, float)
    if p[2] <= BASE_TOP:
        return (f"must lie above the base's top at z = {BASE_TOP * 1e3:g} mm (got z = "
                f"{p[2] * 1e3:.1f} mm)")
    column = spec.module_specs[0].length + spec.extension_range[1]
    radius = LINK_WIDTH / math.sqrt(2.0)  # the 30 mm square link turned about z
    if math.hypot(p[0], p[1]) < radius and p[2] < column:
        return (f"is inside the arm's first module (within {radius * 1e3:.1f} mm of the z "
                f"axis below {column * 1e3:.0f} mm)")
    for ob in obstacles:
        if float(ob.distance(p)[0]) <= 0.0:
            return f"is inside obstacles.{ob.name}"
    if reach:
        distance, longest = float(np.linalg.norm(p)), spec.max_length
        if distance > longest:
            return (f"is outside the arm's reach: {distance * 1e3:.1f} mm from the base, the "
                    f"arm reaches at most {longest * 1e3:.1f} mm")
    return None


def _check_task(task: Goal, label: str) -> None:
    """One goal's numbers in their ranges, named `label.field`."""
    for name, allowed in (("position", GOAL_POSITION), ("rpy", GOAL_ANGLE)):
        value = getattr(task, name)
        _check(len(value) == 3, f"{label}.{name}", "a list of 3 numbers", value)
        _wrap(lambda: allowed.check_list(f"{label}.{name}", value), None)
    if task.orientation_tolerance is not None:
        _wrap(lambda: GOAL_ORIENTATION_TOLERANCE.check(f"{label}.orientation_tolerance",
                                                       task.orientation_tolerance), None)
    _wrap(lambda: GOAL_HOLD.check(f"{label}.hold", task.hold), None)
    timeout = getattr(task, "timeout", None)
    if timeout is not None:
        _wrap(lambda: TASK_TIMEOUT.check(f"{label}.timeout", timeout), None)


def scenario_bounds() -> list[tuple[str, str]]:
    """(field, its range) for every number a scenario can set, in the words of the
    refusals (`emrm scenarios --bounds`, docs/case_study.md)."""
    rows = [("name, obstacles.NAME.name", "1-64 characters of A-Z a-z 0-9 _ . -"),
            ("description", f"at most {MAX_TEXT_LENGTH} characters"),
            ("modules", f"an integer in 1..{MAX_MODULES}"),
            ("obstacles", f"at most {MAX_OBSTACLES}"),
            ("duration / time_step, / control.period, / disturbance_hold",
             f"at most {MAX_STEPS} steps")]
    rows += [(k, r.describe()) for k, r in SCENARIO_RANGES.items()]
    rows += [("goal.position[i]", GOAL_POSITION.describe()),
             ("goal.rpy[i]", GOAL_ANGLE.describe()),
             ("goal.orientation_tolerance", GOAL_ORIENTATION_TOLERANCE.describe()),
             ("goal.hold", GOAL_HOLD.describe()),
             ("tasks", f"1 to {MAX_TASKS} goals, each as goal, and timeout"),
             ("tasks[k].timeout", TASK_TIMEOUT.describe()),
             ("joint_sine.period", SINE_PERIOD.describe()),
             ("disturbance_bound[j], control.switching_gain[j]", EFFORT_BOUND.describe()),
             ("obstacles.NAME.position[i]", POSITION.describe()),
             ("obstacles.NAME.rpy[i]", ANGLE.describe()),
             ("obstacles.NAME.radius, .length, .size[i]", SIZE.describe())]
    rows += [(f"control.{k}", r.describe()) for k, r in CONTROL_RANGES.items()]
    rows += [(f"planner.{k}", r.describe()) for k, r in PlannerParams.RANGES.items()]
    rows += [(f"ik.{k}", r.describe()) for k, r in OcaIkParams.RANGES.items()]
    for c in controllers().values():
        rows += [(f"control.{c.key()}.{k}", r.describe())
                 for k, r in getattr(c.Params, "RANGES", {}).items()]
    return rows


def static_loads(arm: ArmSpec) -> tuple[float, float]:
    """(weight of the moving bodies in N, g sum m_i d_i in N m over the bodies beyond module
    1's bend with d_i their centre of mass's distance from its axis, every extension out):
    the largest load an extension, and any bend or axial joint, can hold statically (the
    arm beyond module 1's bend horizontal, which is the worst lever)."""
    chain = arm.chain()
    bodies = chain.bodies[1:]  # body i + 1 is the child of joint i
    weight = GRAVITY * sum(b.mass for b in bodies)
    stroke = arm.extension_range[1]
    extended = np.cumsum([j.kind == "prismatic" for j in chain.joints]) * stroke
    z = chain.joint_origins_world[:, 2] + extended  # child frames, straight, extended
    bend = next(k for k, j in enumerate(chain.joints) if j.name.endswith("_bend"))
    torque = GRAVITY * sum(b.mass * max(0.0, z[i] + b.com[2] - z[bend])
                           for i, b in enumerate(bodies) if i >= bend)
    return weight, torque


def _check(ok, name, allowed, value):
    if not ok:
        raise ScenarioError(f"{name} must be {allowed} (got {short(value)})")


def _wrap(validate, where):
    try:
        validate() if where is None else validate(where)
    except ValueError as e:
        raise ScenarioError(str(e)) from None


def _ranges(obj, ranges: dict, prefix: str) -> None:
    for name, allowed in ranges.items():
        _wrap(lambda: allowed.check(prefix + name, getattr(obj, name)), None)


def _per_joint(name, values, n, allowed: Range, open_lo: bool = False):
    """Empty, one value for every joint, or one per joint, each in `allowed`."""
    if open_lo:
        allowed = Range(allowed.lo, allowed.hi, allowed.unit, open_lo=True)
    _check(len(values) in (0, 1, n), name, f"empty, one value or {n} values",
           f"{len(values)} values")
    _wrap(lambda: allowed.check_list(name, values), None)


def load_scenario(path: str | Path | None = None, *, text: str | None = None,
                  **overrides) -> Scenario:
    """Load and validate a scenario from a YAML file (or `text`); `overrides` replace
    fields (as the CLI's --controller, --duration, --seed do); a nested field is named
    with dots or double underscores: `**{"control.switching_gain": [4.0]}`."""
    if text is None:
        text = read_scenario_text(path)
    data = parse_yaml_mapping(text)
    for key, value in overrides.items():
        if value is not None:
            set_field(data, key, value)
    _check_renamed(data)
    if "tasks" in data:
        if "goal" in data:
            raise ScenarioError("a scenario gives goal or tasks, not both")
        _check(isinstance(data["tasks"], list) and data["tasks"], "tasks",
               f"a list of 1 to {MAX_TASKS} tasks", data["tasks"])
        _check(len(data["tasks"]) <= MAX_TASKS, "tasks", f"a list of 1 to {MAX_TASKS} tasks",
               f"{len(data['tasks'])} tasks")
    obstacles = data.pop("obstacles", [])
    check_types(Scenario, data)
    try:
        scenario = load_typed(Scenario, data)
    except (RuntimeError, ValueError, TypeError, AttributeError, AssertionError):
        raise ScenarioError(locate(Scenario, data, "")) from None
    scenario.obstacles = _load_obstacles(obstacles)
    return scenario.validate()


def _check_renamed(data: dict) -> None:
    for old, new in RENAMED.items():
        *path, leaf = old.split(".")
        node = data
        for part in path:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and leaf in node:
            raise ScenarioError(f"{old} has moved to {new}")


def _load_obstacles(entries) -> list[Obstacle]:
    """Each entry into the class its `shape` names (DEFAULT_SHAPE if none), strictly
    as Drake loads the rest: an unknown key, or another shape's, is refused."""
    if not isinstance(entries, list):
        raise ScenarioError(f"obstacles must be a list of mappings (got {short(entries)})")
    out = []
    for k, entry in enumerate(entries):
        name = entry.get("name") if isinstance(entry, dict) else None
        label = f"obstacles.{name}" if isinstance(name, str) and name else f"obstacles[{k}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{label} must be a mapping (got {short(entry)})")
        fields = dict(entry)
        try:
            cls = obstacle_class(fields.pop("shape", DEFAULT_SHAPE))
        except ValueError as e:
            raise ScenarioError(f"{label}.{e}") from None
        check_types(cls, fields, label)
        try:
            out.append(load_typed(cls, fields))
        except (RuntimeError, ValueError, TypeError, AttributeError, AssertionError):
            raise ScenarioError(locate(cls, fields, label)) from None
    return out


def committed_scenarios() -> dict[str, Path]:
    """{name: path} of the scenarios shipped in models/scenarios."""
    return {p.stem: p for p in sorted(SCENARIOS_DIR.glob("*.yaml"))}


def _path_or_committed(name_or_path, committed: dict[str, Path], kind: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    if str(name_or_path) not in committed:
        raise ScenarioError(f"{name_or_path!s:.80} is neither a file nor a committed {kind} "
                            f"({', '.join(committed)})")
    return committed[str(name_or_path)]


def scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a committed scenario (`case_study`); a name that is
    neither is a ScenarioError listing the committed ones."""
    return _path_or_committed(name_or_path, committed_scenarios(), "scenario")


def snippet_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a committed snippet of scenario fields in models/
    (`belbic_as_printed`: BELBIC-SMC's eq. 65-68 as printed), for `--include`."""
    return _path_or_committed(name_or_path, {q.stem: q for q in sorted(MODELS_DIR.glob("*.yaml"))},
                              "snippet")


def hyper_redundant_scenario(modules: int, *, base: str = "case_study", **overrides):
    """The case study carried over to an N-module arm (7 to 31 DOF for N = 2..10).

    The dissertation's case study exists only for N = 2, so for any N we keep its geometry
    *relative to the straight start pose*: the goal is the start tip (0, 0, L_N) plus the
    case study's offset (40, 50, 50) mm, with its orientation; the rock sits at 40 % of
    the straight path, as in case_study.yaml. Without disturbance (what the arm and its
    control cost, alone) and with `lift_margin` 2: the extension actuators lift twice the
    weight above them (40 N holds about 5 modules). Extra `overrides` are scenario fields.
    """
    spec = ArmSpec(modules=modules)
    start = np.array([0.0, 0.0, spec.nominal_length])
    offset = np.array([0.040, 0.050, 0.050])
    fields = {"modules": modules, "disturbance": "none", "lift_margin": 2.0,
              "goal.position": (start + offset).tolist(),
              "obstacles": [{"name": "rock1", "shape": "sphere", "radius": 0.008,
                             "position": (start + 0.4 * offset).tolist()}],
              "name": f"hyper_redundant_{modules}", **overrides}
    return load_scenario(scenario_path(base), **fields)
