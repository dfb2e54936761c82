"""Driving the arm by hand: Drake's JointSliders on a scenario's arm in Meshcat, with a
readout of what the configuration means (the end-effector pose, the manipulability of
dissertation eq. 28-30 and the distance to the nearest obstacle), updated at every slider move.

`arm_readout` is the numeric core; `build_slider_diagram` wires the station (the nominal
arm: no uncertainty, no disturbance, no dynamics needed), the sliders and a `Readout`
system whose forced publish (JointSliders publishes the diagram on every change) calls
a callback with the readout, e.g. to update a notebook's display.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import QueryObject
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from emrm_drake.analysis.manipulability import measures
from emrm_drake.experiments.scenario import Scenario
from emrm_drake.experiments.station import make_station
from emrm_drake.mechanics.kinematics import forward_kinematics
from emrm_drake.systems.sensors import min_obstacle_clearance

READOUT_RANGE = 0.5  # m: obstacles farther than this read as this far


def arm_readout(spec, q, query: QueryObject | None = None, obstacle_ids=()) -> dict:
    """The end-effector pose, the manipulability measures (docs/analysis.md) and, with a
    query, the smallest distance from the arm to the obstacles, at configuration q."""
    q = np.asarray(q, float)
    X = forward_kinematics(spec, q)
    m = measures(spec, q)
    out = {"ee_position_m": X[:3, 3].tolist(),
           "ee_rpy_rad": RollPitchYaw(X[:3, :3]).vector().tolist(),
           "yoshikawa": float(m["yoshikawa"]),
           "inverse_condition_number": float(m["inverse_condition_number"])}
    if query is not None and len(obstacle_ids):
        out["nearest_obstacle_m"] = float(min_obstacle_clearance(query, obstacle_ids,
                                                                 READOUT_RANGE))
    return out


def readout_text(r: dict) -> str:
    """One line of a readout, in mm and degrees."""
    p = np.asarray(r["ee_position_m"]) * 1e3
    rpy = np.degrees(r["ee_rpy_rad"])
    text = (f"tip at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm, rpy ({rpy[0]:.1f}, {rpy[1]:.1f}, "
            f"{rpy[2]:.1f}) deg; Yoshikawa w {r['yoshikawa']:.3g}, 1/kappa "
            f"{r['inverse_condition_number']:.3g}")
    if "nearest_obstacle_m" in r:
        text += f"; nearest obstacle {r['nearest_obstacle_m'] * 1e3:.1f} mm"
    return text


class Readout(LeafSystem):
    """Inputs `state` (the plant's) and `query_object`; on every forced publish, calls
    `callback(arm_readout(...))` and keeps the last readout in `last`."""

    def __init__(self, spec, obstacle_ids, callback=None):
        super().__init__()
        self._spec, self._ids, self._callback = spec, list(obstacle_ids), callback
        n = spec.num_dof
        self._n = n
        self._state = self.DeclareVectorInputPort("state", 2 * n)
        self._query = self.DeclareAbstractInputPort("query_object", Value(QueryObject()))
        self.DeclareForcedPublishEvent(self._publish)
        self.last = None

    def _publish(self, context):
        q = self._state.Eval(context)[:self._n]
        self.last = arm_readout(self._spec, q, self._query.Eval(context), self._ids)
        if self._callback is not None:
            self._callback(self.last)


def build_slider_diagram(scenario: Scenario, meshcat, callback=None):
    """(diagram, sliders, readout) for the scenario's nominal arm and obstacles in
    `meshcat`: call `sliders.Run(diagram)` to drive it (Escape or the Meshcat button
    stops), or set a configuration and `diagram.ForcedPublish(context)` to read it out."""
    from pydrake.multibody.meshcat import JointSliders

    s = dataclasses.replace(scenario, uncertainty=0.0, disturbance="none")
    station = make_station(s, meshcat)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    sliders = builder.AddNamedSystem("sliders", JointSliders(meshcat, station.plant,
                                                             initial_value=s.q0()))
    readout = builder.AddNamedSystem("readout", Readout(s.spec(), station.obstacle_ids,
                                                        callback))
    builder.Connect(station.diagram.GetOutputPort("state"), readout.GetInputPort("state"))
    builder.Connect(station.diagram.GetOutputPort("query_object"),
                    readout.GetInputPort("query_object"))
    frame_arm(meshcat, s)
    return builder.Build(), sliders, readout


def frame_arm(meshcat, scenario: Scenario):
    """Camera on the arm's reach at full extension and the obstacles (not Meshcat's
    default, from which a 0.4 m arm is a few pixels); world axes hidden."""
    from emrm_drake.runtime.replay import frame_camera

    spec = scenario.spec()
    reach = spec.max_length
    points = [np.array([[0.0, 0.0, 0.0], [0.0, 0.0, reach]]),
              0.3 * reach * np.array([[1, 0, 0.5], [-1, 0, 0.5], [0, 1, 0.5], [0, -1, 0.5]])]
    for ob in scenario.obstacles:
        points.append(np.asarray(ob.position, float) + ob.bounding_radius() * np.vstack(
            [np.eye(3), -np.eye(3)]))
    meshcat.SetProperty("/Axes", "visible", False)
    frame_camera(meshcat, np.vstack(points), margin=1.2)
