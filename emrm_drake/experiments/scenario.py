"""Scenarios as typed YAML (the style of manipulation's scenario files), loaded strictly.

Every field has a type; an unknown field, a value of the wrong type or out of range is a
`ScenarioError` whose one-line message names the field (`goal.position[1]`,
`obstacles.rock1.radius`, `planner.max_speed`). Geometric checks that need the arm (an
unreachable goal, an obstacle overlapping the arm at the start) live in
`check_geometry`, run by the case-study builder before anything is written.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load

from emrm_drake.arm.sdf import MODELS_DIR
from emrm_drake.arm.spec import MAX_MODULES, ArmSpec
from emrm_drake.systems.obstacles import Obstacle
from emrm_drake.systems.controllers import BelbicGains
from emrm_drake.systems.oca_ik import OcaIkParams
from emrm_drake.systems.planner import PlannerParams

CONTROLLERS = ("belbic-smc", "smc", "smc-boundary", "computed-torque")
DISTURBANCES = ("none", "eq78", "eq79")
SCENARIOS_DIR = MODELS_DIR / "scenarios"


class ScenarioError(ValueError):
    """A scenario that cannot run; the message is one line naming the field."""


@dataclass
class Goal:
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.4])  # m
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # rad, Drake's RollPitchYaw


@dataclass
class ControlParams:
    """The controllers' shared settings: the seed uses the same switching gain for SMC's
    K_r and BELBIC-SMC's K_m."""

    period: float = 1e-3  # s
    # K_r = K_m per joint (N or N m): one value for all, one per joint, or empty for the
    # automatic bound (case_study.switching_gains: 1.5 x the disturbance's peak over the
    # run + 5 % of the effort limit for the model uncertainty)
    switching_gain: list[float] = field(default_factory=list)
    # phi of sat(s / phi) per joint (m/s or rad/s), smc-boundary's layer and the one
    # BELBIC-SMC's learning starts from; empty: 2 h K / M0_jj, the band one switching
    # tick moves s by
    boundary_layer: list[float] = field(default_factory=list)
    belbic: BelbicGains = field(default_factory=BelbicGains)

    def validate(self, where: str = "control") -> None:
        if not (_is_num(self.period) and self.period > 0):
            raise ValueError(f"{where}.period must be a number > 0 (got {self.period!r})")
        for name in ("switching_gain", "boundary_layer"):
            value = getattr(self, name)
            if not all(_is_num(v) and v > 0 for v in value):
                raise ValueError(f"{where}.{name} must be numbers > 0 (got {value!r})")
        if self.period > 0.01:
            raise ValueError(f"{where}.period must be at most 0.01 s (got {self.period!r})")


@dataclass
class Scenario:
    name: str = "scenario"
    modules: int = 2
    uncertainty: float = 0.05  # fraction of every length and mass
    seed: int = 1
    start_q: list[float] = field(default_factory=list)  # empty: all zero
    goal: Goal = field(default_factory=Goal)
    obstacles: list[Obstacle] = field(default_factory=list)
    disturbance: str = "eq79"
    # s: how long each rand(0, 1) of eq. 79 is held. The seed does not say; the default is
    # the control period, as in the single-link benchmark (docs/controllers.md). 0.1 s,
    # Simulink's Uniform Random Number default, changed no conclusion here.
    disturbance_hold: float = 0.001
    controller: str = "belbic-smc"
    duration: float = 2.0  # s
    sensor_range: float = 0.010  # m
    goal_tolerance: float = 0.004  # m
    time_step: float = 1e-3  # s, the simulated plant
    sliding_slope: float = 10.0  # 1/s, the seed's case study
    planner: PlannerParams = field(default_factory=PlannerParams)
    ik: OcaIkParams = field(default_factory=OcaIkParams)
    control: ControlParams = field(default_factory=ControlParams)

    def spec(self) -> ArmSpec:
        return ArmSpec(modules=self.modules)

    def q0(self) -> np.ndarray:
        n = self.spec().num_dof
        return np.zeros(n) if not self.start_q else np.asarray(self.start_q, float)

    def validate(self) -> "Scenario":
        _check(isinstance(self.name, str) and self.name, "name", "a non-empty string", self.name)
        _check(_is_int(self.modules) and 1 <= self.modules <= MAX_MODULES, "modules",
               f"an integer in 1..{MAX_MODULES}", self.modules)
        _check(_is_num(self.uncertainty) and 0 <= self.uncertainty <= 0.5, "uncertainty",
               "a fraction in [0, 0.5]", self.uncertainty)
        _check(_is_int(self.seed) and self.seed >= 0, "seed", "an integer >= 0", self.seed)
        n = self.spec().num_dof
        if self.start_q:
            _check(len(self.start_q) == n, "start_q", f"a list of {n} joint values", self.start_q)
            chain = self.spec().chain()
            for k, (v, j) in enumerate(zip(self.start_q, chain.joints)):
                _check(j.lower <= v <= j.upper, f"start_q[{k}]",
                       f"within {j.name}'s range [{j.lower:g}, {j.upper:g}]", v)
        for name in ("position", "rpy"):
            value = getattr(self.goal, name)
            _check(len(value) == 3 and all(_is_num(v) for v in value), f"goal.{name}",
                   "a list of 3 numbers", value)
        names = [o.name for o in self.obstacles]
        for k, ob in enumerate(self.obstacles):
            try:
                ob.validate("obstacles")
            except ValueError as e:
                raise ScenarioError(str(e)) from None
            if names.count(ob.name) > 1:
                raise ScenarioError(f"obstacles[{k}].name {ob.name!r} is used twice")
        _check(self.disturbance in DISTURBANCES, "disturbance",
               f"one of {', '.join(DISTURBANCES)}", self.disturbance)
        _check(self.controller in CONTROLLERS, "controller", f"one of {', '.join(CONTROLLERS)}",
               self.controller)
        for name, lo in (("duration", 0.0), ("sensor_range", 0.0), ("goal_tolerance", 0.0),
                         ("disturbance_hold", 0.0),
                         ("time_step", 0.0), ("sliding_slope", 0.0)):
            value = getattr(self, name)
            _check(_is_num(value) and value > lo, name, f"a number > {lo:g}", value)
        _check(self.time_step <= 0.01, "time_step", "at most 0.01 s", self.time_step)
        # one source for the sensing range and the goal surface; the SOI cannot exceed
        # what the sensors see
        self.ik.sensor_range = self.sensor_range
        self.ik.surface_of_influence = min(self.ik.surface_of_influence, self.sensor_range)
        self.planner.goal_tolerance = self.goal_tolerance
        for name in ("switching_gain", "boundary_layer"):
            k = len(getattr(self.control, name))
            _check(k in (0, 1, n), f"control.{name}", f"empty, one value or {n} values", k)
        for block in ("planner", "ik", "control"):
            try:
                getattr(self, block).validate(block)
            except ValueError as e:
                raise ScenarioError(str(e)) from None
        return self


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check(ok, name, allowed, value):
    if not ok:
        raise ScenarioError(f"{name} must be {allowed} (got {value!r})")


# ------------------------------------------------------------------ strict loading


def _convert(tp, value, where: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{where or 'scenario'} must be a mapping (got {value!r})")
        return _from_dict(tp, value, where)
    if origin in (list, typing.List):
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{where} must be a list (got {value!r})")
        out = []
        for k, v in enumerate(value):
            label = f"{where}[{k}]"
            if dataclasses.is_dataclass(item) and isinstance(v, dict) and "name" in v:
                label = f"{where}.{v['name']}"
            out.append(_convert(item, v, label))
        return out
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return value if value is None else _convert(args[0], value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where} must be a number (got {value!r})")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where} must be an integer (got {value!r})")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where} must be a string (got {value!r})")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} must be true or false (got {value!r})")
        return value
    raise TypeError(f"unsupported field type {tp!r} at {where}")


def _from_dict(cls, data: dict, where: str = ""):
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            label = f"{where}.{key}" if where else key
            raise ScenarioError(f"unknown field {label!r} (allowed: {', '.join(sorted(known))})")
    kwargs = {k: _convert(hints[k], v, f"{where}.{k}" if where else k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ValueError as e:  # a dataclass that checks itself (e.g. BelbicGains)
        raise ScenarioError(f"{where}: {e}" if where else str(e)) from None


def load_scenario(path: str | Path | None = None, *, text: str | None = None,
                  **overrides) -> Scenario:
    """Load and validate a scenario from a YAML file (or `text`); `overrides` replace
    fields (as the CLI's --controller, --duration, --seed do); a nested field is named
    with dots or double underscores: `**{"control.switching_gain": 4.0}`."""
    if text is None:
        path = Path(path)
        if not path.is_file():
            raise ScenarioError(f"scenario file not found: {path}")
        text = path.read_text()
    try:
        data = yaml_load(data=text) if text.strip() else {}
    except RuntimeError as e:
        raise ScenarioError(f"not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ScenarioError("a scenario must be a YAML mapping of fields")
    for key, value in overrides.items():
        if value is None:
            continue
        *path, leaf = key.replace("__", ".").split(".")
        node = data
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ScenarioError(f"{'.'.join(path)} is not a mapping; cannot set {key}")
        node[leaf] = value
    return _from_dict(Scenario, data).validate()


def scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a committed scenario (`case_study`)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    return SCENARIOS_DIR / f"{p}.yaml"
