# bd_ros configuration, in `ros2 run bd_ros <node> --ros-args --params-file` form.
# Every value here overrides a declared default (see README "Parameters"); bd-sim reads the same
# file (`bd-sim --config config/bd_ros.yaml`) and simulates the same robot. The `/**/` prefix makes
# a section apply to the node in any namespace (`-r __ns:=/robot2`).
/**/dynamics_node:
  ros__parameters:
    robot_type: spring
    radius1_m: 26.0e-6        # sphere 1, 1.11 g/cm^3
    radius2_m: 14.0e-6        # sphere 2, 0.30 g/cm^3 (hollow glass)
    rest_length_m: 1.5e-3     # delta = 3R/(4L) = 0.01
    viscosity_pa_s: 1.0e-3    # water
    omega_rad_s: 125.66370614359172   # 20 Hz container vibration
    excess_mass_kg: 8.0e-12
    stiffness_n_m: 9.5e-6     # k* = 0.2
    model: averaged
    forcing_a_m_s2: 200.0     # g = (-a sin wt, b cos wt): about 20 g along x
    forcing_b_m_s2: 80.0
    initial_x_m: 0.0
    initial_y_m: 0.0
    initial_heading_rad: 0.0
    update_rate_hz: 50.0
    # Thermal noise off (the deterministic model); room temperature is temperature_k: 293.0
    # (D_t = 5.4e-15 m^2/s: about 1 um of diffusion in 100 s against 65 um of travel; the
    # heading diffuses far less). The demo then misses a course by up to 1.2 degrees now and
    # then, over its 100 s windows: at its 100x the controller updates only one to two times
    # a simulated second, too seldom to correct the position reliably (docs/noise.md, sec. 8).
    temperature_k: 0.0
    noise_seed: 0
    # The averaged model moves on the time scale of many forcing periods (50 ms at 20 Hz) and
    # its noise is additive, so one forcing period per noise cell costs little and loses
    # nothing; with model: full use 1 ms (the spring relaxes in 18 ms).
    noise_step_s: 0.05
    # The heading controller sends its commands as forcing schedules that end (its
    # schedule_horizon_s); a single command on `forcing` (or the initial forcing) holds this
    # long and then goes to zero, so nothing drives the robot on unattended (0: for ever).
    forcing_timeout_s: 30.0

/**/heading_controller_node:
  ros__parameters:
    robot_type: spring
    radius1_m: 26.0e-6
    radius2_m: 14.0e-6
    rest_length_m: 1.5e-3
    viscosity_pa_s: 1.0e-3
    omega_rad_s: 125.66370614359172
    excess_mass_kg: 8.0e-12
    stiffness_n_m: 9.5e-6
    max_amplitude_m_s2: 300.0
    control_rate_hz: 10.0
    goal_tolerance_m: 5.0e-6   # stop within 5 um of a goal_pose
