"""emrm_drake: the modular extendable redundant manipulator of H. Yi (2012), in Drake.

The public face; everything else is reachable by its layer (docs/architecture.md):

    from emrm_drake import ArmSpec, forward_kinematics, load_scenario, run_scenario
    spec = ArmSpec()                                    # the seed's 2-module, 7-DOF arm
    forward_kinematics(spec, [0.0] * 7)[:3, 3]          # -> [0, 0, 0.4] m
    metrics = run_scenario(load_scenario(scenario_path("case_study")), "runs/cs")
"""

from emrm_drake.arm.plant import make_plant, uncertain_arm
from emrm_drake.arm.spec import ArmSpec, EndEffectorSpec, ModuleSpec, SerpentineSpec
from emrm_drake.experiments.case_study import build_case_study, run_scenario
from emrm_drake.experiments.scenario import Scenario, ScenarioError, load_scenario, scenario_path
from emrm_drake.experiments.station import make_station
from emrm_drake.mechanics.dynamics import inverse_dynamics, mass_matrix
from emrm_drake.mechanics.kinematics import forward_kinematics, space_jacobian, tip_point_jacobian

__all__ = ["ArmSpec", "EndEffectorSpec", "ModuleSpec", "SerpentineSpec", "make_plant",
           "uncertain_arm", "forward_kinematics", "space_jacobian", "tip_point_jacobian",
           "inverse_dynamics", "mass_matrix", "Scenario", "ScenarioError", "load_scenario",
           "scenario_path", "make_station", "build_case_study", "run_scenario"]
__version__ = "0.1.0"
