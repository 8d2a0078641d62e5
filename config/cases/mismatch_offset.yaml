# Standard case "mismatch_offset" (math.md §6): "mismatch" plus an initial offset of 0.05 rad
# on both joints (the paper's identical knee MTE of 0.0529 rad suggests one).
exo_plant_sim:
  ros__parameters:
    mass_scale: 1.2
    inertia_scale: 1.2
    damping: [1.0, 0.5]
    initial_offset: [0.05, 0.05]
