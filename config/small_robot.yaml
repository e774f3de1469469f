# A robot ten times smaller than the shipped one (same shape, same sphere densities), in a
# container vibrating at 2 Hz, at room temperature: small enough that thermal noise matters
# (Peclet number over its length about 36 at 293 K; drift dominates diffusion only after about
# 20 minutes). bd-sim --config config/small_robot.yaml simulates it; docs/noise_trajectory.png
# shows its noisy trajectories against the noise-free one (docs/make_noise_figure.py).
/**/dynamics_node:
  ros__parameters:
    robot_type: spring
    radius1_m: 2.6e-6         # sphere 1, 1.11 g/cm^3
    radius2_m: 1.4e-6         # sphere 2, 0.30 g/cm^3
    rest_length_m: 150.0e-6   # delta = 3R/(4L) = 0.01
    viscosity_pa_s: 1.0e-3    # water
    omega_rad_s: 12.566370614359172   # 2 Hz container vibration
    excess_mass_kg: 8.0e-15   # m = 1.1e-4, m |g| = 0.05 at 450 m/s^2
    stiffness_n_m: 9.5e-8     # k* = 0.2
    model: averaged
    forcing_a_m_s2: 450.0
    forcing_b_m_s2: 180.0
    temperature_k: 293.0      # D_t = 5.4e-14 m^2/s, D_r = 1.0e-5 rad^2/s
    noise_seed: 0
    noise_step_s: 0.01        # the spring relaxes in 0.18 s, the heading in 46 s
    update_rate_hz: 10.0

/**/heading_controller_node:
  ros__parameters:
    robot_type: spring
    radius1_m: 2.6e-6
    radius2_m: 1.4e-6
    rest_length_m: 150.0e-6
    viscosity_pa_s: 1.0e-3
    omega_rad_s: 12.566370614359172
    excess_mass_kg: 8.0e-15
    stiffness_n_m: 9.5e-8
    max_amplitude_m_s2: 450.0
    min_stiffness_n_m: 1.0e-10
    max_stiffness_n_m: 1.0e-4
    control_rate_hz: 1.0
    goal_tolerance_m: 5.0e-6
