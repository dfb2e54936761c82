# The dissertation's setting: a goal pose in open space a short way from the straight
# start's tip (its case study: 75 mm away, turned 0.5 rad), at most one small rock on the
# way. Goals lie 20-120 mm from the base's z axis, 360-460 mm up, about the dissertation's
# start tip (0, 0, 400) mm; the tool axis within 0.5 rad of vertical, leaning toward the
# goal's side.
name: open_reach
description: "Open space: a goal 20-120 mm out and 360-460 mm up, at most one rock on the way"
approach: [0.0, 0.0, 0.4]
goal:
  radius: [0.02, 0.12]
  azimuth: [-3.141593, 3.141593]
  height: [0.36, 0.46]
  tilt: [0.0, 0.5]
  heading: [-0.3, 0.3]
  roll: [-0.5, 0.5]
obstacles:
  count: [0, 1]
  size: [0.005, 0.010]
  along: [0.3, 0.7]
  offset: [0.0, 0.005]
hold: 2.0
orientation_tolerance: 5.0
