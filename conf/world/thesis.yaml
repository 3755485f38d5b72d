# The thesis's world (section 2.1, 4.1): a 1 m x 1 m open box, spheres on the floor.
box_size: 1.0
wall_height: 0.2
gravity: 9.81
physics_hz: 240
radii: [0.04, 0.07, 0.09]            # R
masses: [0.2, 0.4, 0.6]              # M
rolling_frictions: [0.0001, 0.01]    # F
palette:                             # C, ordered
  - [0.729, 0.298, 0.251]
  - [0.271, 0.753, 0.592]
  - [0.341, 0.204, 0.522]
  - [0.659, 0.682, 0.243]
  - [0.533, 0.455, 0.851]
  - [0.412, 0.627, 0.314]
  - [0.745, 0.392, 0.698]
  - [0.737, 0.490, 0.212]
# Fixed per-sphere dynamics (known constants, not inferred).
lateral_friction: 0.5
spinning_friction: 0.001
restitution: 0.9
# What settings hold fixed: `friction` fixes r, m and colour; `mass` and
# `mass_friction` fix colour. Indices into radii / masses / palette.
fixed_radius_index: 1
fixed_mass_index: 1
fixed_color_index: 0
