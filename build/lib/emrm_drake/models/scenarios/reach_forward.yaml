# A low reach forward (goal: the forward kinematics of q = (15 mm, 0.5, 0.3, 15 mm, -0.6,
# 0.35, -0.25), rounded), past a rock just below the straight path at 40 % of the way,
# with a box beside module 1 that the IR sensors see from the start (9 mm off its face).
name: reach_forward
description: "A low reach forward past a rock, beside a box; its goal lies inside the rock's influence"
modules: 2
uncertainty: 0.05
seed: 1
goal: {position: [0.0736, 0.041, 0.4112], rpy: [-0.452, 0.59, -0.193]}
obstacles:
  - {name: rock, shape: sphere, radius: 0.006, position: [0.029, 0.018, 0.397]}
  - {name: block, shape: box, size: [0.012, 0.03, 0.04], position: [-0.030, 0.0, 0.30]}
disturbance: eq79
controller: belbic-smc
duration: 4.0
sliding_slope: 10.0
