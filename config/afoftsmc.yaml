# AFOFTSMC, the paper's section 3.4 values (Zhou et al. 2023). Use with
#   exo_controller --ros-args --params-file config/afoftsmc.yaml
exo_controller:
  ros__parameters:
    use_sim_time: true
    controller_type: afoftsmc
    trigger: state                 # state: answer each state | timer: own 1 kHz timer
    publish_internals: true
    recorders: 0                   # recorders to wait for on every output (0: start at once)
    # Safety (README "Safety"). The paper reports no saturation, so its scenario runs without
    # torque limits: set torque_limit (and a rate limit) for hardware.
    torque_limit: [.inf, .inf]     # N·m
    torque_rate_limit: [.inf, .inf]
    soft_lower: [-0.60, -0.08]     # range-of-motion guard [rad]
    soft_upper: [2.00, 2.30]
    velocity_limit: [8.0, 12.0]    # rad/s
    safe_torque: zero              # zero | damping
    state_timeout: 0.05            # s, real time only
    recovery: auto                 # auto | manual
    joint_names: [hip_flexion_r, knee_flexion_r]
    dt: 0.001
    model:
      discretization: euler        # euler | lagrangian (math.md §2)
      height: 1.814                # nominal model: Winter's tables for 1.814 m, 72.6 kg
      mass: 72.6
    afoftsmc:
      c1: [15.0, 10.0]
      c2: [100.0, 100.0]
      lambda: -1.7
      beta_q: 3                    # beta = 3/5
      beta_p: 5
      epsilon: 500.0
      m: 2.0
      delta: 160.0
      sigma: [0.6, 0.6]
      alpha: 0.5
      memory: 100                  # GL memory L: not given in the paper (README: "GL memory")
      predict_fractional: false    # true: D^λ at k+1 in u_eq; false: eq (18) as printed
