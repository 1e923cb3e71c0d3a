# Tiny scenes for tests and quick checks: 160x120 pixels, 3-5 parcels, short physics.
suite: default
image: {width: 160, height: 120}
parcels:
  count: [3, 5]
  texture_px: 64
physics:
  max_settle_steps: 900
pick:
  lift_steps: 32
  hold_steps: 16
  resettle_steps: 16
  max_order_trials: 12
