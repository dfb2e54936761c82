# A goal 100-400 mm behind a square wall opening, or at the bottom of a square duct, 60-120
# mm across (inside). The mouth's centre lies 120-200 mm from the base's z axis and 250-380 mm
# up; the opening's axis is the line from the dissertation's start tip (0, 0, 400) mm through
# the mouth, and the tool points along it within 0.15 rad.
name: through_opening
description: "A goal 100-400 mm behind a wall opening or down a duct, 60-120 mm across"
approach: [0.0, 0.0, 0.4]
goal:
  azimuth: [-3.141593, 3.141593]
  height: [0.25, 0.38]
  tilt: [-0.15, 0.15]
  heading: [-0.2, 0.2]
  roll: [-0.5, 0.5]
obstacles:
  count: [0, 0]
opening:
  kinds: [wall, duct]
  depth: [0.10, 0.40]
  width: [0.06, 0.12]
  distance: [0.12, 0.20]
hold: 2.0
orientation_tolerance: 5.0
