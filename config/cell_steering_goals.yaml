# The demo's triangle: each robot of config/cell_steering.yaml to a corner (metres).
#   bd-sim --config config/cell_steering.yaml --goals config/cell_steering_goals.yaml
r1: [100.0e-6, -35.0e-6]
r2: [15.0e-6, 115.0e-6]
r3: [-70.0e-6, -35.0e-6]
