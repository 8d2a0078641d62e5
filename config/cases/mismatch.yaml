# Standard case "mismatch" (math.md §6): plant masses and inertias +20 %,
# unmodelled viscous damping B = diag(1.0, 0.5) N·m·s/rad.
exo_plant_sim:
  ros__parameters:
    mass_scale: 1.2
    inertia_scale: 1.2
    damping: [1.0, 0.5]
    initial_offset: [0.0, 0.0]
