# Standard case "nominal" (math.md §6): plant parameters = the controller's, x(0) on the reference.
exo_plant_sim:
  ros__parameters:
    mass_scale: 1.0
    inertia_scale: 1.0
    damping: [0.0, 0.0]
    initial_offset: [0.0, 0.0]
