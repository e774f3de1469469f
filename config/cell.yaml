# A fluid cell: three robots of different build in one oscillating fluid, one forcing for all
# (`ros2 run bd_ros dynamics_node --ros-args --params-file config/cell.yaml`, or
# `bd-sim --config config/cell.yaml`). The forcing's third value is the stiffness: each spring
# robot gets NAME.stiffness_scale times it; a rod robot keeps its own rod_amplitude_m. Any
# nested value not given is the top-level one. Robots start 3 mm apart (rest length 1.5 mm:
# the cell is dilute, no interaction between robots is modelled).
/**/dynamics_node:
  ros__parameters:
    viscosity_pa_s: 1.0e-3    # water: the cell's fluid
    omega_rad_s: 125.66370614359172   # 20 Hz container vibration
    radius1_m: 26.0e-6
    radius2_m: 14.0e-6
    rest_length_m: 1.5e-3
    excess_mass_kg: 8.0e-12
    stiffness_n_m: 9.5e-6     # the commanded stiffness at start
    model: averaged
    forcing_a_m_s2: 200.0
    forcing_b_m_s2: 80.0
    update_rate_hz: 50.0
    robots: [soft, stiff, rod]
    soft:                     # the default robot (Phi = -0.42 at this forcing)
      initial_heading_rad: 0.5
    stiff:                    # a twice stiffer spring, nearly equal spheres
      radius1_m: 20.0e-6
      radius2_m: 18.0e-6
      stiffness_scale: 2.0
      initial_x_m: 3.0e-3
      initial_heading_rad: 0.5
    rod:                      # a rod whose length oscillates by 60 um
      robot_type: rod
      rod_amplitude_m: 60.0e-6
      initial_x_m: 6.0e-3
      initial_heading_rad: 0.5
