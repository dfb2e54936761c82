# An inspection tour: the case study's 2-module arm visits four goals in turn, each held
# for 0.5 s before the next (5 s timeout), sweeping clockwise about the base past four
# rocks, one beside each leg (the first is the case study's, on its straight path). The
# goals after the first are the nominal arm's forward kinematics at the case study's end
# configuration (q = (26 mm, 1.173, 0.276, 28 mm, -0.847, 0.211, 0.408)) with module 1
# turned by -0.7, -1.4 and -2.1 rad and the bends changed by up to 0.1 rad (rounded).
# Eq. 79 grows with time: past 4 s its bound on the end-effector joint (0.5 t N m) exceeds
# that joint's 2 N m. Scaled by 0.3, its bound at the tour's 13 s end is about the
# unscaled one at the case study's 4 s end.
name: inspection_tour
description: "An inspection tour: the 2-module arm visits four goals in turn past four rocks, 5 % uncertainty, eq. 79 scaled to the case study's peak"
modules: 2
uncertainty: 0.05
seed: 1
tasks:
  - {position: [0.040, 0.050, 0.450], rpy: [0.2, 0.4, 0.25], hold: 0.5, timeout: 5.0}
  - {position: [0.0608, 0.0128, 0.4425], rpy: [0.19, 0.39, -0.44], hold: 0.5, timeout: 5.0}
  - {position: [0.0786, -0.0376, 0.4236], rpy: [0.08, 0.54, -1.21], hold: 0.5, timeout: 5.0}
  - {position: [0.023, -0.0577, 0.4425], rpy: [0.19, 0.39, -1.84], hold: 0.5}
obstacles:
  - {name: rock1, shape: sphere, radius: 0.008, position: [0.016, 0.020, 0.426]}
  - {name: rock2, shape: sphere, radius: 0.006, position: [0.064, 0.038, 0.447]}
  - {name: rock3, shape: sphere, radius: 0.006, position: [0.080, -0.012, 0.434]}
  - {name: rock4, shape: sphere, radius: 0.006, position: [0.060, -0.056, 0.433]}
disturbance: eq79
disturbance_scale: 0.3
controller: belbic-smc
duration: 13.0
sliding_slope: 10.0
