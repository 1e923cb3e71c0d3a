# Condition suite "bright": the analogue of seed 003's 1600 lm bulb (Table 4.1).
suite: bright
lighting:
  level: bright
  lumens: [1600.0, 1600.0]
