# A reach forward-right (goal from the forward kinematics of a configuration with two
# thirds of each extension used, rounded) under a rock on the straight path, with a box
# ledge beside the goal that the end-effector must approach without touching.
name: reach_right
description: "A reach forward-right under a rock to a goal beside a box ledge"
modules: 2
uncertainty: 0.05
seed: 1
goal: {position: [0.045, -0.070, 0.420], rpy: [0.45, 0.6, -0.3]}
obstacles:
  - {name: rock, shape: sphere, radius: 0.006, position: [0.016, -0.025, 0.414]}
  - {name: ledge, shape: box, size: [0.012, 0.04, 0.02], position: [0.088, -0.06, 0.40]}
disturbance: eq79
controller: belbic-smc
duration: 4.0
sliding_slope: 10.0
