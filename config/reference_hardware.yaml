# The reference for a robot (README "On hardware", "Therapy sessions"): a therapy session on the
# wall clock. The leg stands in the standing posture until ~/start, ramps into the gait over two
# cycles, stops on ~/stop at the next right heel strike, and goes to standing with the reference
# frozen on the e-stop (/exo/estop) or a controller fault on /diagnostics; after that only a new
# ~/start walks again. Bring the leg to the standing posture before the controller starts.
exo_reference:
  ros__parameters:
    use_sim_time: false
    joint_names: [hip_flexion_r, knee_flexion_r]
    dt: 0.001
    gait:
      source: builtin              # or a path to an OpenSim .mot/.sto or a CSV of joint angles
      cadence_scale: 0.8           # live: ros2 param set /exo_reference gait.cadence_scale 1.0
      rom_scale: 0.8               # live, refused if the gait would leave limit_lower/upper
      step_height_scale: 1.0       # live
      phase: 0.0                   # walking starts at right heel strike
    window: 1.0                    # rolling windows: they carry the session's commands
    point_spacing: 0.001
    sample_rate: 100.0
    session:
      enabled: true
      script: ""                   # "" = wait for ~/start
      standing: [0.0, 0.0]         # hip, knee [rad]
      start_steps: 4.0             # two gait cycles into the gait
      stop_steps: 4.0              # and out of it
      stop_phases: [0.0]
      change_time: 2.0             # live changes ramp over 2 s
      command_lead: 0.1
      stop_on: [fault, e-stop, stale states]
