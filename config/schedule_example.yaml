# A forcing schedule, as bd-sim --schedule reads it (the forcing_schedule message in YAML):
#   bd-sim --config config/bd_ros.yaml --schedule config/schedule_example.yaml
# Piecewise constant, not interpolated: each point's positions hold from its time_from_start
# (seconds) until the next point's; the last point is the end (then zero forcing, or the last
# forcing with schedule_end: hold). Joints in any order; a rod robot names rod_amplitude.
joint_names: [a, b, stiffness]
points:
  - {time_from_start: 0.0, positions: [300.0, 20.0, 1.0e-5]}
  - {time_from_start: 12.5, positions: [-300.0, 40.0, 2.0e-5]}
  - {time_from_start: 30.0, positions: [-300.0, 40.0, 2.0e-5]}
