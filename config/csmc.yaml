# CSMC baseline, eq (49)-(50) of Zhou et al. 2023 (after Gao et al. 1995).
exo_controller:
  ros__parameters:
    use_sim_time: true
    controller_type: csmc
    trigger: state                 # state: answer each state | timer: own 1 kHz timer
    publish_internals: true
    recorders: 0                   # wait for this many extra subscribers on each output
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
