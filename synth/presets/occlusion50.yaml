# Condition suite "occlusion50": document bags planted over target parcels so that about half of each
# target's sorting face is hidden (seed 003: objects occluded by about 50 %).
suite: occlusion50
occlusion:
  target_degree: 0.5
  targets: 2
