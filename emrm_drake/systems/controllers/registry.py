"""The controllers' registry: every module of this package that defines a `Controller`
subclass decorated with `@register` is a controller, found when the package is imported.
Everything that lists controllers (the scenario's allowed values and its `control` blocks,
the CLI's choices, `emrm compare`, the link example, the gain search, the sweeps' and the
suites' legends) reads this registry, so adding one is one module and one test.
"""

from __future__ import annotations

import abc
import importlib
import pkgutil
import re
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

PORTS_IN = ("estimated_state", "desired_state", "desired_acceleration")
PORT_OUT = "generalized_force"
NAME = re.compile(r"[a-z][a-z0-9]*(-[a-z0-9]+)*")
_NOT_PLUGINS = {"blocks", "registry"}
# The roles the dissertation's claims, the defaults and the joint sweep refer to: the
# only place outside a controller's own module that names one (docs/controllers.md).
DISSERTATION = "belbic-smc"  # the dissertation's controller, every scenario's default
CONVENTIONAL = "smc"  # the conventional SMC the dissertation compares it with
BOUNDARY_LAYER = "smc-boundary"  # the standard chattering fix, the comparisons' third arm
MODEL_BASED = "computed-torque"  # the model-based yardstick (the joint sweep's tracker)


class ControllerError(ValueError):
    """A controller that cannot be registered or built; the message is one line."""


@dataclass(frozen=True)
class DesignInputs:
    """What a gain design may use, per joint in velocity order: all of it is known before
    the run (never the realised disturbance draws), so the gains are the same for every
    seed (docs/controllers.md, "The gain design")."""

    period: float  # s, the control period h
    slope: float  # 1/s, the sliding surface's alpha
    disturbance_bound: np.ndarray  # D (N or N m)
    nominal_force_bound: np.ndarray  # F (N or N m)
    start_inertia: np.ndarray  # M0_jj at the start configuration (kg or kg m^2)
    switching_gain: np.ndarray  # K = gain_margin (D + uncertainty F), or the scenario's
    boundary_layer: np.ndarray  # phi = boundary_layer_factor h K / M0_jj, or the scenario's


class Controller(abc.ABC):
    """A joint-space controller: its names, its parameter block, its gain design and its
    law as a Drake diagram with the ports `estimated_state`, `desired_state`,
    `desired_acceleration` in and `generalized_force` out, discrete at the control period.

    Subclass it in a module of this package and decorate the class with `@register`."""

    name: ClassVar[str] = ""  # the one spelling: scenario, CLI, metrics.json, tables
    label: ClassVar[str] = ""  # in tables and legends
    color: ClassVar[str] = "0.5"  # in plots (a matplotlib colour)
    rank: ClassVar[int] = 100  # lists are ordered by (rank, name)
    # the controller's own parameters: a dataclass, the scenario block `control.<key>`
    # (a `validate(where)` method, if it has one, raises ValueError naming the field)
    Params: ClassVar[type | None] = None
    # emrm tune: scenario field -> (lo, hi) of the search; empty: not offered
    tunable: ClassVar[dict] = {}
    # emrm sweep --vary: a short name -> a scenario field
    aliases: ClassVar[dict] = {}
    # an old scenario field -> its new place: refused with a one-line pointer
    renamed: ClassVar[dict] = {}

    @classmethod
    def key(cls) -> str:
        """The scenario block's name: `control.<key>`."""
        return cls.name.replace("-", "_")

    def design(self, inputs: DesignInputs, params):
        """The gains `build` takes, from the a-priori `inputs` and the parameter block."""
        return None

    @abc.abstractmethod
    def build(self, nominal_plant, gains, params, inputs: DesignInputs,
              diagnostics: bool = True):
        """The law as a Diagram on `nominal_plant`. With `diagnostics`, optional outputs
        (`robust_force`, a learning state) for the metrics; without, nothing evaluates
        them at every tick."""

    def describe(self, gains, params) -> str:
        """One line on the design for a run's summary."""
        return ""


_REGISTRY: dict[str, Controller] = {}


def register(cls):
    """Class decorator: add a Controller subclass to the registry (its name must be new)."""
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ControllerError(f"{cls!r} is not a Controller subclass")
    if not (isinstance(cls.name, str) and NAME.fullmatch(cls.name)):
        raise ControllerError(f"controller name {cls.name!r} must be lower-case words "
                              "joined by '-'")
    if cls.name in _REGISTRY and type(_REGISTRY[cls.name]) is not cls:
        raise ControllerError(f"controller {cls.name!r} is registered twice")
    if not cls.label:
        raise ControllerError(f"controller {cls.name!r} needs a label")
    try:
        _REGISTRY[cls.name] = cls()
    except TypeError as e:  # an abstract method left out (`build`)
        raise ControllerError(f"controller {cls.name!r}: {e}") from None
    return cls


def unregister(name: str) -> None:
    """Remove a controller (a test's temporary one)."""
    _REGISTRY.pop(name, None)


def discover() -> None:
    """Import every plug-in module of this package (each registers itself)."""
    package = __name__.rsplit(".", 1)[0]
    path = importlib.import_module(package).__path__
    for info in sorted(pkgutil.iter_modules(path), key=lambda m: m.name):
        if info.name not in _NOT_PLUGINS and not info.name.startswith("_"):
            importlib.import_module(f"{package}.{info.name}")


def controllers() -> dict[str, Controller]:
    """{name: controller}, ordered by (rank, name)."""
    return dict(sorted(_REGISTRY.items(), key=lambda kv: (kv[1].rank, kv[0])))


def controller_names() -> tuple[str, ...]:
    return tuple(controllers())


def get_controller(name: str) -> Controller:
    if name not in _REGISTRY:
        raise ControllerError(f"controller must be one of {', '.join(controller_names())} "
                              f"(got {name!r})")
    return _REGISTRY[name]


def label(name: str) -> str:
    """The controller's label; an unknown name as it is (a table of old runs)."""
    c = _REGISTRY.get(name)
    return c.label if c is not None else name


def color(name: str) -> str:
    c = _REGISTRY.get(name)
    return c.color if c is not None else "0.5"


def build_checked(controller: Controller, nominal_plant, gains, params,
                  inputs: DesignInputs, diagnostics: bool = True):
    """`controller.build`, refused with one line when the diagram lacks a port or has
    continuous state: the closed loop is discrete at the control period, and a continuous
    state (e.g. the integral of Drake's PidController) makes the simulator integrate the
    whole loop in continuous time, where Drake's compiled laws abort the process."""
    diagram = controller.build(nominal_plant, gains, params, inputs, diagnostics)
    missing = [p for p in PORTS_IN if not diagram.HasInputPort(p)]
    missing += [] if diagram.HasOutputPort(PORT_OUT) else [PORT_OUT]
    if missing:
        raise ControllerError(f"controller {controller.name!r} has no port "
                              f"{', '.join(missing)}")
    states = diagram.CreateDefaultContext().num_continuous_states()
    if states:
        raise ControllerError(
            f"controller {controller.name!r} has {states} continuous state(s); the loop is "
            f"discrete at the control period ({inputs.period:g} s): make its state discrete "
            "(e.g. an integral updated every period)")
    diagram.set_name(controller.name)
    return diagram
