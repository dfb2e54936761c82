# A sideways reach to the left with the bend planes turned back (goal: the forward
# kinematics of q = (15 mm, 2.2 - pi, -0.3, 15 mm, 0, -0.25, 0.2), rounded), past a rock
# just beside the straight path at 40 % of the way, with a post behind module 2 that the
# IR sensors see at the start.
name: reach_left
description: "A sideways reach to the left past a rock, with a post behind module 2"
modules: 2
uncertainty: 0.05
seed: 1
goal: {position: [-0.052, 0.058, 0.415], rpy: [0.2, -0.55, -0.94]}
obstacles:
  - {name: rock, shape: sphere, radius: 0.007, position: [-0.0163, 0.0272, 0.406]}
  - {name: post, shape: cylinder, radius: 0.006, length: 0.10, position: [0.030, -0.018, 0.33]}
disturbance: eq79
controller: belbic-smc
duration: 4.0
sliding_slope: 10.0
