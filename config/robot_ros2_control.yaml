# The simulated leg as a ros2_control robot, to rehearse the hardware setup: exo_plant_sim with
# time_mode ros2_control behaves on the wire like a controller_manager (update_rate = 1/dt on the
# wall clock) running joint_state_broadcaster and effort_controllers/JointGroupEffortController
# (ros2_controllers, jazzy):
#   /joint_states                 sensor_msgs/JointState, SystemDefaultsQoS, every update, stamped
#                                 with the wall clock (epoch), every joint of ros2_control.joints in
#                                 that order (the other leg and the ankles report 0);
#   /effort_controller/commands   std_msgs/Float64MultiArray, SystemDefaultsQoS, values in the order
#                                 of ros2_control.command_joints; the last command is applied on
#                                 every update, forever; an all-NaN command is ignored, a wrong size
#                                 refused (logged at most once a second); zero torque before any.
# No /clock, no other command topic. Like a robot it starts at once (nobody needs to listen) and
# where it stands (q = 0, the leg hanging, at rest), not on the reference.
#   exo_plant_sim --ros-args --params-file config/robot_ros2_control.yaml
exo_plant_sim:
  ros__parameters:
    use_sim_time: false
    time_mode: ros2_control
    joint_names: [hip_flexion_r, knee_flexion_r]   # the two joints simulated
    dt: 0.001                      # update_rate 1000 Hz
    duration: 3600.0               # one hour of wall time, then exit 0 (Ctrl-C stops it earlier)
    min_subscribers: 0
    autostart: true
    thread_priority: 50            # the update loop as controller_manager runs it (SCHED_FIFO 50)
    lock_memory: true
    gc: freeze
    start_on_reference: false      # true: wait for exo_reference and start on its first point
    initial_position: [0.0, 0.0]
    initial_velocity: [0.0, 0.0]
    torque_limit: [120.0, 80.0]    # actuator peak torque [N·m] (hip, knee)
    disturbance: sin_k             # the paper's [5 sin k, -5 sin k] N·m
    disturbance_amplitude: [5.0, -5.0]
    ros2_control:
      # the robot's joints in URDF order (joint_state_broadcaster's order): right knee before hip
      joints: [hip_flexion_l, knee_flexion_l, ankle_angle_l, ankle_angle_r, knee_flexion_r,
               hip_flexion_r]
      # the JointGroupEffortController's `joints`: the order of the command's values
      command_joints: [hip_flexion_r, knee_flexion_r]
      # ros2_control has no command timeout (ros2_controllers#95): 0 = off, the last torque
      # stays applied if the controller dies; e.g. 0.05 applies safe_torque after 50 ms
      command_timeout: 0.0
    safe_torque: zero              # zero | damping (with safe_damping)
    safe_damping: [2.0, 1.0]
