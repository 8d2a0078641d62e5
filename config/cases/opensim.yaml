# Standard case "opensim" (issue 8, docs/opensim.md): the plant is OpenSim's Gait10dof18musc leg
# scaled to subject01 (the paper's 1814 mm, 72.6 kg subject and co-simulation platform), pelvis
# fixed, right hip and knee free, muscles removed; the controller keeps its two-link nominal
# model (Winter's segments), so the model mismatch is the one the paper had. No extra damping,
# no initial offset; the paper's disturbance (plant_sim.yaml) is kept. Needs the opensim extra.
exo_plant_sim:
  ros__parameters:
    model: opensim
    opensim:
      model_file: ""          # empty = the model shipped in exo_plant_sim/data/
      muscles: remove         # remove | passive (right-leg muscles, zero excitation)
      accuracy: 1.0e-7           # relative, per step; see docs/opensim.md for cost vs accuracy
    mass_scale: 1.0
    inertia_scale: 1.0
    damping: [0.0, 0.0]
    initial_offset: [0.0, 0.0]
