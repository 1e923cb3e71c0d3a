# Condition suite "dim": the analogue of seed 003's 450 lm bulb (Table 4.1).
suite: dim
lighting:
  level: dim
  lumens: [450.0, 450.0]
