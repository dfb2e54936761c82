# The dissertation's single-link benchmark (ch. VI, eq. 77-78, Fig. 15-17): one 3-DOF module
# without end-effector, 10 % uncertainty on its lengths and masses, the eq. 78
# disturbances, sliding slope 5, and a joint-space reference (joint_sine: q_d = c - A
# cos(2 pi t / 2.5 s), at rest at t = 0; the arm starts at rest at the range centre c).
# `emrm link-example` runs every controller on it; docs/controllers.md.
name: link_example
description: "The dissertation's single-link benchmark: one module tracks a joint-space sine, 10 % uncertainty, eq. 78"
modules: 1
end_effector: false
uncertainty: 0.10
seed: 0
joint_sine: {period: 2.5}
disturbance: eq78
controller: belbic-smc
duration: 7.5
sliding_slope: 5.0
