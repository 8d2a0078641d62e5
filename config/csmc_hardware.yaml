# CSMC for a real robot (ros2_control: joint_state_broadcaster + JointGroupEffortController
# named effort_controller), and for the simulated one (config/robot_ros2_control.yaml). Same law
# and gains as config/csmc.yaml (the paper's), with what hardware needs: wall-clock time,
# torque limits, delay compensation, manual recovery. README "On hardware".
#   ros2 run exo_afoftsmc exo_controller --ros-args --params-file csmc_hardware.yaml
exo_controller:
  ros__parameters:
    use_sim_time: false            # the robot's wall clock (epoch stamps)
    controller_type: csmc
    trigger: state                 # state: answer each state | timer: own 1 kHz timer
    publish_internals: true
    recorders: 0                   # recorders to wait for on every output (0: start at once)
    # Safety (README "Safety"): limits on, as a real actuator needs them.
    torque_limit: [120.0, 80.0]    # N·m (hip, knee): set your actuators' limits
    torque_rate_limit: [.inf, .inf]
    soft_lower: [-0.60, -0.08]     # range-of-motion guard [rad]
    soft_upper: [2.00, 2.30]
    velocity_limit: [8.0, 12.0]    # rad/s
    safe_torque: zero              # zero | damping
    state_timeout: 0.05            # s, real time only
    delay_compensation: adaptive   # the law answers the state its command will act on: one period
                                   # ahead, more when the answer is late (README "On hardware")
    delay_steps: 1
    recovery: manual               # after stale states or an e-stop: resume only on ~/enable true
    # Real-time execution of the loop's thread (README "Real-time execution"), as
    # controller_manager's defaults: SCHED_FIFO 50 where permitted (else one warning).
    thread_priority: 50
    lock_memory: true
    cpu_affinity: ""               # e.g. "1": pin the loop to a core kept free of other work
    gc: freeze
    joint_names: [hip_flexion_r, knee_flexion_r]
    dt: 0.001
    model:
      discretization: euler
      height: 1.814
      mass: 72.6
    csmc:
      c: [15.0, 10.0]
      eps_c: [0.01, 0.01]
      q_c: 50.0                    # not given in the paper (README)
