# Standard case "session" (issue 15): a scripted therapy session on the mismatch plant (+20 %
# masses and inertias, unmodelled damping B = diag(1.0, 0.5) N·m·s/rad, the paper's
# disturbance): stand 1 s, walk 6 gait cycles at cadence 1.0, then 4 at 0.8, stop at the next
# right heel strike, stand 1 s. The plant starts in the standing posture (the reference at t = 0).
exo_plant_sim:
  ros__parameters:
    mass_scale: 1.2
    inertia_scale: 1.2
    damping: [1.0, 0.5]
    initial_offset: [0.0, 0.0]
    duration: 17.0
exo_reference:
  ros__parameters:
    window: 1.0                    # a session needs rolling windows (they carry its commands)
    session:
      enabled: true
      script: "stand 1; walk 6 cadence=1.0; walk 4 cadence=0.8; stop; stand 1"
      standing: [0.0, 0.0]         # hip, knee [rad]
      start_steps: 2.0             # ramp into the gait over 2 steps (one cycle)
      stop_steps: 2.0
      stop_phases: [0.0]           # stop at right heel strike: finish the cycle
      change_time: 1.0             # cadence 1.0 -> 0.8 over 1 s
