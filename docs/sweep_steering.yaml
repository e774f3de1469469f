# Steering map of the shipped robot (config/bd_ros.yaml): which forcing b (at the config's
# a = 200 m/s^2, so b/a from -1.5 to 1.5) and spring stiffness give which course and speed,
# and where no straight motion exists (grey). Run from the repository root:
#   bd-sweep docs/sweep_steering.yaml --out runs/sweep_steering
base: config/bd_ros.yaml
model: averaged
vary:
  forcing_b_m_s2: {linspace: [-300, 300, 121]}
  stiffness_n_m: {logspace: [1.0e-7, 1.0e-3, 81]}
plot:
  - {x: forcing_b_m_s2, x_per: forcing_a_m_s2, y: stiffness_n_m, value: [course_rad, speed_m_s]}
