"""emrm_drake: the modular extendable redundant manipulator of H. Yi (2012), in Drake.

The public face; everything else is reachable by its layer (docs/architecture.md):

    from emrm_drake import ArmSpec, forward_kinematics, load_scenario, run_scenario
    spec = ArmSpec()                                    # the dissertation's 2-module, 7-DOF arm
    forward_kinematics(spec, [0.0] * 7)[:3, 3]          # -> [0, 0, 0.4] m
    metrics = run_scenario(load_scenario(scenario_path("case_study")), "runs/cs")

The names are imported on first use, so that `python -m emrm_drake` and the `emrm`
command start (and can be interrupted) before pydrake is imported.
"""

import importlib

_HOMES = {
    "emrm_drake.arm.plant": ["make_plant", "uncertain_arm"],
    "emrm_drake.arm.spec": ["ArmSpec", "EndEffectorSpec", "ModuleSpec", "SerpentineSpec"],
    "emrm_drake.experiments.case_study": ["build_case_study", "run_scenario"],
    "emrm_drake.experiments.scenario": ["Scenario", "ScenarioError", "load_scenario",
                                        "scenario_path"],
    "emrm_drake.experiments.station": ["make_station"],
    "emrm_drake.mechanics.dynamics": ["inverse_dynamics", "mass_matrix"],
    "emrm_drake.mechanics.kinematics": ["forward_kinematics", "space_jacobian",
                                        "tip_point_jacobian"],
}
_HOME_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = ["ArmSpec", "EndEffectorSpec", "ModuleSpec", "SerpentineSpec", "make_plant",
           "uncertain_arm", "forward_kinematics", "space_jacobian", "tip_point_jacobian",
           "inverse_dynamics", "mass_matrix", "Scenario", "ScenarioError", "load_scenario",
           "scenario_path", "make_station", "build_case_study", "run_scenario"]
__version__ = "0.1.0"


def __getattr__(name):
    if name not in _HOME_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOME_OF[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
