# A hyper-redundant arm in a confined space: six modules (19 joints) rise through a square
# duct of box walls (80 mm inside, 30 mm links, from z = 200 to 750 mm), and the three
# modules above it bend and extend to a goal 183 mm from the straight start's tip, past a
# rock. The goal is 1.16 m up: out of a two-module arm's reach (460 mm). The goal pose is
# the nominal arm's forward kinematics with modules 1-3 straight (extensions 15 mm each,
# module 4 turned 0.6 rad, bends 0.25, 0.3 and 0.2 rad in modules 4-6). lift_margin 2:
# every actuator holds twice its largest static load. Sliding slope 160 /s, the generated
# suite's: at the dissertation's 10 /s the light axial joints of a long arm settle too far off
# (docs/planning.md). Without disturbance: under eq. 79, which grows with time, the arm
# holds the 4 mm goal until its extensions saturate near the end (docs/planning.md).
name: confined_duct
description: "Six modules rise through an 80 mm duct and bend past a rock to a goal 1.16 m up, out of a two-module arm's reach"
modules: 6
lift_margin: 2.0
uncertainty: 0.05
seed: 1
goal: {position: [0.1464, 0.1002, 1.1644], rpy: [0.0, 0.75, 0.6]}
obstacles:
  - {name: duct_px, shape: box, size: [0.010, 0.100, 0.550], position: [0.045, 0.0, 0.475]}
  - {name: duct_nx, shape: box, size: [0.010, 0.100, 0.550], position: [-0.045, 0.0, 0.475]}
  - {name: duct_py, shape: box, size: [0.080, 0.010, 0.550], position: [0.0, 0.045, 0.475]}
  - {name: duct_ny, shape: box, size: [0.080, 0.010, 0.550], position: [0.0, -0.045, 0.475]}
  - {name: rock, shape: sphere, radius: 0.008, position: [0.075, 0.045, 1.150]}
disturbance: none
controller: belbic-smc
sliding_slope: 160.0
duration: 8.0
