# FTSMC baseline, eq (51)-(52) of Zhou et al. 2023 (after Wang et al. 2020), corrected (math.md §5).
exo_controller:
  ros__parameters:
    use_sim_time: true
    controller_type: ftsmc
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
      discretization: euler
      height: 1.814
      mass: 72.6
    ftsmc:
      c1: [15.0, 10.0]
      c2: [0.05, 0.05]
      alpha: 0.5
      eps_c: [0.01, 0.01]
      q_c: 50.0                    # not given in the paper (README)
      literal_eq51: false          # true: eq (51) as printed (its s-dynamics diverge)
