# Simulated 2-DOF leg, the paper's scenario: 3 s at T = 1 ms, [5 sin k, -5 sin k] N·m disturbance.
exo_plant_sim:
  ros__parameters:
    joint_names: [hip_flexion_r, knee_flexion_r]
    dt: 0.001
    substeps: 10
    duration: 3.0
    leg:
      height: 1.814
      mass: 72.6
      exo_thigh_mass: 0.0
      exo_shank_mass: 0.0
    mass_scale: 1.0
    inertia_scale: 1.0
    com_scale: 1.0
    damping: [0.0, 0.0]
    stiffness: [0.0, 0.0]
    torque_limit: [.inf, .inf]
    joint_lower: [-0.70, -0.10]
    joint_upper: [2.10, 2.40]
    disturbance: sin_k
    disturbance_amplitude: [5.0, -5.0]
    disturbance_omega: 1.0
    start_on_reference: true
    initial_offset: [0.0, 0.0]
    time_mode: lockstep            # lockstep (simulated time) | realtime | ros2_control (see robot_ros2_control.yaml)
    min_subscribers: 1             # start once /joint_states has this many subscribers
    clock_period: 0.01             # /clock every 10 ms of simulated time (0 = every step)
    clock_subscribers: 0           # ... and /clock this many
    autostart: true
    resend_period: 1.0
    lockstep_timeout: 10.0         # lockstep: fail the run (exit 1) after this long without a command [s]
    command_timeout: 0.02          # realtime: safe_torque while the held command is older than this [s]
    safe_torque: zero              # zero | damping
    safe_damping: [2.0, 1.0]
