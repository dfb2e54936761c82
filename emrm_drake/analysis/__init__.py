"""Analyses of an arm spec (dissertation ch. II, III and VII): reachable workspace, manipulability,
singularities and the module-count design optimisation. Numeric cores are vectorised numpy
on `emrm_drake.mechanics.kinematics`; Drake is used only as a reference (tests) and for the static
torque cross-check in `design`."""
