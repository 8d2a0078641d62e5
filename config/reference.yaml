# Reference gait: OpenSim subject01 right leg, level walking (see exo_reference/data/README.md).
exo_reference:
  ros__parameters:
    use_sim_time: true
    joint_names: [hip_flexion_r, knee_flexion_r]
    dt: 0.001
    gait:
      source: builtin              # or a path to an OpenSim .mot/.sto or a CSV of joint angles
      hip_column: ""               # "" = auto-detect
      knee_column: ""
      angle_unit: auto             # auto | rad | deg
      period: 0.0                  # 0 = builtin value (1.2289 s) or estimated from the file
      harmonics: 10
      cadence_scale: 1.0
      rom_scale: 1.0
      ramp_time: 0.0               # the paper starts on the gait; > 0 ramps in from standing
      phase: 0.0                   # 0 = right heel strike
    duration: 3.1                  # trajectory length when window = 0 [s]
    window: 0.0                    # > 0: rolling windows of this length (long runs)
    point_spacing: 0.001
    sample_rate: 100.0
