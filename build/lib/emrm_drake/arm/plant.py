"""Drake plants of an arm spec: the only place that turns a spec into a MultibodyPlant."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from emrm_drake.arm.sdf import spec_to_sdf


DEFAULT_TIME_STEP = 1e-3  # s: a discrete plant enforces the joint limits as constraints


def add_arm(plant: MultibodyPlant, spec):
    """Parse `spec`'s SDF into `plant` (strict: a warning is an error); returns the
    ModelInstanceIndex."""
    parser = Parser(plant)
    parser.SetStrictParsing()
    (instance,) = parser.AddModels(file_contents=spec_to_sdf(spec), file_type="sdf")
    return instance


def make_plant(spec, time_step: float = 0.0) -> MultibodyPlant:
    """A finalized plant of `spec` alone, without a SceneGraph (for kinematics, dynamics
    and a controller's nominal model). time_step 0 gives a continuous plant."""
    plant = MultibodyPlant(time_step)
    add_arm(plant, spec)
    plant.Finalize()
    return plant


def add_plant_and_scene_graph(builder: DiagramBuilder, spec,
                              time_step: float = DEFAULT_TIME_STEP):
    """Add a (not yet finalized) plant of `spec` and a SceneGraph to `builder`.

    Returns (plant, scene_graph, model_instance). Callers add obstacles, then Finalize().
    """
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=time_step)
    instance = add_arm(plant, spec)
    return plant, scene_graph, instance


def arm_collision_geometries(plant: MultibodyPlant) -> dict:
    """{GeometryId: body name} of the collision geometry of every body but the world's
    (obstacles are world geometry): what a range sensor on the arm needs to tell which link
    sees an obstacle, without holding the plant."""
    from pydrake.multibody.tree import BodyIndex

    out = {}
    for i in range(1, plant.num_bodies()):
        body = plant.get_body(BodyIndex(i))
        for gid in plant.GetCollisionGeometriesForBody(body):
            out[gid] = body.name()
    return out


def tip_frame(plant: MultibodyPlant):
    return plant.GetFrameByName("ee_tip")


@dataclass(frozen=True)
class UncertainArm:
    """The pair every experiment uses: the simulated (true, perturbed) arm and the
    nominal arm the controller knows. Never hand `true_spec` to a controller."""

    nominal_spec: object
    true_spec: object
    fraction: float
    seed: int

    def nominal_plant(self) -> MultibodyPlant:
        """A continuous, finalized plant of the nominal arm (a controller's M0, f0)."""
        return make_plant(self.nominal_spec)


def uncertain_arm(spec, fraction: float, seed: int) -> UncertainArm:
    """Perturb every length and mass of `spec` by up to `fraction` (seeded: the same
    seed gives the same true arm)."""
    true_spec = spec.perturbed(fraction, np.random.default_rng(seed))
    return UncertainArm(nominal_spec=spec, true_spec=true_spec, fraction=fraction, seed=seed)
