# The open reach's goals among 5 to 10 obstacles of 5-15 mm, each within 25 mm of the
# straight path from the dissertation's start tip (0, 0, 400) mm to the goal.
name: cluttered
description: "A goal 20-120 mm out and 360-460 mm up among 5-10 obstacles near the path"
approach: [0.0, 0.0, 0.4]
goal:
  radius: [0.02, 0.12]
  azimuth: [-3.141593, 3.141593]
  height: [0.36, 0.46]
  tilt: [0.0, 0.5]
  heading: [-0.3, 0.3]
  roll: [-0.5, 0.5]
obstacles:
  count: [5, 10]
  size: [0.005, 0.015]
  along: [0.1, 0.9]
  offset: [0.0, 0.010]
hold: 2.0
orientation_tolerance: 5.0
