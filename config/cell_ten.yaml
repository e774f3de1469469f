# Ten robots of different build in one fluid cell, one forcing for all, steered to their own
# goals by the cell controller. One file for both nodes:
#   ros2 run bd_ros dynamics_node --ros-args --params-file config/cell_ten.yaml
#   ros2 run bd_ros cell_controller_node --ros-args --params-file config/cell_ten.yaml
# or, without ROS, bd-sim --config config/cell_ten.yaml --goals config/cell_ten_goals.yaml.
#
# The builds: the shipped robot's fluid, rest length (1.5 mm) and excess mass (8e-12 kg), the
# sphere radii varied with their sum kept at 40 um, and the spring's stiffness_scale. What
# steers the robots apart is the steering ratio, stiffness_scale / (R1 R2) (docs/ensemble.md,
# sec. 1): here each robot's is 1.25 times the one before (from r1 to r10, a factor of 7.4
# in all). Buildable: with M = 8e-12 kg the heavy sphere has a density of 1.10 to 1.14 g/cm^3
# (polymer) and the light one of 0.22 to 0.53 g/cm^3 (a hollow glass sphere); a light sphere
# under about 13 um would need a density below 0.15 g/cm^3. The speed at |a| = |b| = 300
# m/s^2 goes with R1 - R2: 0.9 um/s (24/16 um) to 1.6 um/s (26.5/13.5 um).
#
# The cell: two rows of five, 4 mm apart (a robot is 1.5 mm long: more than two lengths
# between any two), in 16 by 4 mm. The controller's model of each robot (its nested
# NAME.radius1_m, ...) is here the true build.
/**/dynamics_node:
  ros__parameters:
    forcing_a_m_s2: 0.0
    forcing_b_m_s2: 0.0
    update_rate_hz: 1.0       # the robots' time constants are ~10 s
    robot_topics: false       # the cell's poses topic is what the controller reads
    temperature_k: 0.0        # 293.0: room temperature, each robot diffuses ~1 um per 100 s
    noise_seed: 0
    noise_step_s: 0.05        # one forcing period per noise cell (averaged model)
    forcing_timeout_s: 30.0   # a single forcing command holds 30 s (the controller: schedules)
    robots: [r1, r2, r3, r4, r5, r6, r7, r8, r9, r10]
    r1:
      radius1_m: 24.5e-6
      radius2_m: 15.5e-6
      stiffness_scale: 0.35
      initial_x_m: 0.0
      initial_y_m: 0.0
      initial_heading_rad: -1.72
    r2:
      radius1_m: 26.0e-6
      radius2_m: 14.0e-6
      stiffness_scale: 0.42
      initial_x_m: 4.0e-3
      initial_y_m: 0.0
      initial_heading_rad: 2.22
    r3:
      radius1_m: 25.0e-6
      radius2_m: 15.0e-6
      stiffness_scale: 0.54
      initial_x_m: 8.0e-3
      initial_y_m: 0.0
      initial_heading_rad: -1.22
    r4:
      radius1_m: 26.5e-6
      radius2_m: 13.5e-6
      stiffness_scale: 0.65
      initial_x_m: 12.0e-3
      initial_y_m: 0.0
      initial_heading_rad: 2.95
    r5:
      radius1_m: 24.0e-6
      radius2_m: 16.0e-6
      stiffness_scale: 0.87
      initial_x_m: 16.0e-3
      initial_y_m: 0.0
      initial_heading_rad: 0.11
    r6:                       # the shipped robot's spheres, a 3% stiffer spring
      radius1_m: 26.0e-6
      radius2_m: 14.0e-6
      stiffness_scale: 1.03
      initial_x_m: 0.0
      initial_y_m: 4.0e-3
      initial_heading_rad: -1.12
    r7:
      radius1_m: 25.5e-6
      radius2_m: 14.5e-6
      stiffness_scale: 1.31
      initial_x_m: 4.0e-3
      initial_y_m: 4.0e-3
      initial_heading_rad: -1.37
    r8:
      radius1_m: 24.5e-6
      radius2_m: 15.5e-6
      stiffness_scale: 1.68
      initial_x_m: 8.0e-3
      initial_y_m: 4.0e-3
      initial_heading_rad: 0.67
    r9:
      radius1_m: 26.5e-6
      radius2_m: 13.5e-6
      stiffness_scale: 1.98
      initial_x_m: 12.0e-3
      initial_y_m: 4.0e-3
      initial_heading_rad: -1.04
    r10:
      radius1_m: 25.0e-6
      radius2_m: 15.0e-6
      stiffness_scale: 2.6
      initial_x_m: 16.0e-3
      initial_y_m: 4.0e-3
      initial_heading_rad: 1.12
/**/cell_controller_node:
  ros__parameters:
    robots: [r1, r2, r3, r4, r5, r6, r7, r8, r9, r10]
    control_rate_hz: 1.0      # the plans' time grid, and the retry period when no plan is found
    goal_tolerance_m: 5.0e-6
    schedule_horizon_s: 10.0  # each plan is sent 10 s at a time, re-planned from the poses at its end
    r1: {radius1_m: 24.5e-6, radius2_m: 15.5e-6, stiffness_scale: 0.35}
    r2: {radius1_m: 26.0e-6, radius2_m: 14.0e-6, stiffness_scale: 0.42}
    r3: {radius1_m: 25.0e-6, radius2_m: 15.0e-6, stiffness_scale: 0.54}
    r4: {radius1_m: 26.5e-6, radius2_m: 13.5e-6, stiffness_scale: 0.65}
    r5: {radius1_m: 24.0e-6, radius2_m: 16.0e-6, stiffness_scale: 0.87}
    r6: {radius1_m: 26.0e-6, radius2_m: 14.0e-6, stiffness_scale: 1.03}
    r7: {radius1_m: 25.5e-6, radius2_m: 14.5e-6, stiffness_scale: 1.31}
    r8: {radius1_m: 24.5e-6, radius2_m: 15.5e-6, stiffness_scale: 1.68}
    r9: {radius1_m: 26.5e-6, radius2_m: 13.5e-6, stiffness_scale: 1.98}
    r10: {radius1_m: 25.0e-6, radius2_m: 15.0e-6, stiffness_scale: 2.6}
