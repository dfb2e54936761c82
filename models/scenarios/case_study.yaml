# The dissertation's case study (ch. VII): start (0, 0, 400) mm, goal (40, 50, 450) mm with
# roll-pitch-yaw (0.2, 0.4, 0.25) rad, 5 % uncertainty on every length and mass, sliding
# slope 10, eq. 79 disturbances. The dissertation gives no obstacle layout; ours puts a 16 mm rock
# on the straight path at 40 % of the way, where the dissertation's path deviates
# ((5-15, 5-20, 410-420) mm).
name: case_study
description: "The dissertation's case study: a 2-module arm reaches a goal pose past a rock, 5 % uncertainty, eq. 79"
modules: 2
uncertainty: 0.05
seed: 1
goal: {position: [0.040, 0.050, 0.450], rpy: [0.2, 0.4, 0.25]}
obstacles:
  - {name: rock1, shape: sphere, radius: 0.008, position: [0.016, 0.020, 0.426]}
disturbance: eq79
controller: belbic-smc
duration: 4.0
sensor_range: 0.010
goal_tolerance: 0.004
sliding_slope: 10.0
