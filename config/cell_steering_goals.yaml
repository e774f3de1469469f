# The demo's triangle: each robot of config/cell_steering.yaml to a corner (metres), 70 to 120
# um from its start; robots and goals stay more than two robot lengths (3 mm) apart.
#   bd-sim --config config/cell_steering.yaml --goals config/cell_steering_goals.yaml
r1: [100.0e-6, -35.0e-6]
r2: [3.965e-3, 115.0e-6]
r3: [1.93e-3, 3.375e-3]
