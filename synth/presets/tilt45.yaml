# Condition suite "tilt45": the camera at 45 degrees from top-down (seed 003 tests 0 vs 45 degrees).
suite: tilt45
camera:
  tilt_deg: [45.0, 45.0]
