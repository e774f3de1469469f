# Ensemble steering: three robots of different build in one fluid cell, one forcing for all,
# steered to their own goals by the cell controller. One file for both nodes:
#   ros2 run bd_ros dynamics_node --ros-args --params-file config/cell_steering.yaml
#   ros2 run bd_ros cell_controller_node --ros-args --params-file config/cell_steering.yaml
# then a goal per robot on NAME/goal_pose (RViz "2D Goal Pose" with the topic set to it).
# The controller's model of each robot is its own copy of the builds (NAME.radius1_m, ...):
# here the true ones. The robots start 4 mm apart (a robot is 1.5 mm long: two lengths and
# more). Robots that differ in the ratio of spring stiffness to R1 R2 settle on
# different headings under one forcing; that difference is what steers them apart.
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
    robots: [r1, r2, r3]
    r1:                       # the default robot
      initial_heading_rad: 0.3
    r2:                       # a twice stiffer spring, less unequal spheres
      radius1_m: 24.0e-6
      radius2_m: 16.0e-6
      stiffness_scale: 2.0
      initial_x_m: 4.0e-3
      initial_heading_rad: 1.0
    r3:                       # a softer spring, more unequal spheres
      radius1_m: 28.0e-6
      radius2_m: 12.0e-6
      stiffness_scale: 0.5
      initial_x_m: 2.0e-3
      initial_y_m: 3.46e-3
      initial_heading_rad: -0.5
/**/cell_controller_node:
  ros__parameters:
    robots: [r1, r2, r3]
    control_rate_hz: 1.0      # the plans' time grid, and the retry period when no plan is found
    goal_tolerance_m: 4.0e-6
    schedule_horizon_s: 10.0  # each plan is sent 10 s at a time, re-planned from the poses at its end
    r2:
      radius1_m: 24.0e-6
      radius2_m: 16.0e-6
      stiffness_scale: 2.0
    r3:
      radius1_m: 28.0e-6
      radius2_m: 12.0e-6
      stiffness_scale: 0.5
