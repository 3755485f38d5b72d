world:
  box_size: 1.0
  wall_height: 0.2
  gravity: 9.81
  physics_hz: 240
  radii:
  - 0.04
  - 0.07
  - 0.09
  masses:
  - 0.2
  - 0.4
  - 0.6
  rolling_frictions:
  - 0.0001
  - 0.01
  palette:
  - - 0.729
    - 0.298
    - 0.251
  - - 0.271
    - 0.753
    - 0.592
  - - 0.341
    - 0.204
    - 0.522
  - - 0.659
    - 0.682
    - 0.243
  - - 0.533
    - 0.455
    - 0.851
  - - 0.412
    - 0.627
    - 0.314
  - - 0.745
    - 0.392
    - 0.698
  - - 0.737
    - 0.49
    - 0.212
  lateral_friction: 0.5
  spinning_friction: 0.001
  restitution: 0.9
  fixed_radius_index: 1
  fixed_mass_index: 1
  fixed_color_index: 0
camera:
  width: 256
  height: 256
  distance: 100.0
  view: null
  floor: plain
  walls: hidden
  sphere_segments: 32
seed: 0
grid:
  settings:
  - mass
  - friction
  - material
  - mass_friction
  flows:
  - farneback
  - spynet
  ablation:
    settings:
    - friction
    flows:
    - farneback
    - spynet
    inputs:
    - flow
  variants:
    settings:
    - friction
    flows:
    - farneback
    inputs:
    - buffer
buffer:
  q: 3
  future: 20
generate:
  num_balls: 3
  fps: 30
  duration_s: 2.0
  max_speed: 2.5
  initial_spin: zero
  sims:
    train: 48
    val: 24
    test: 40
flow:
  windows:
    train: 4
    val: 2
    test: 6
  backward_splits:
  - val
  farneback:
    scale: 0.5
    pyr_scale: 0.5
    levels: 3
    winsize: 15
    iterations: 3
    poly_n: 5
    poly_sigma: 1.2
    flags: 0
  spynet:
    weights: null
    levels: 6
    scale: 0.25
    train:
      max_sims: 0
      pairs_per_sim: 6
      crop: 48
      iterations:
      - 100
      - 100
      - 100
      - 100
      - 2400
      - 1200
      batch_size: 4
      lr: 0.0003
      schedule: cosine
      moving_weight: 10
      skip_unlearned: true
train:
  epochs: 1
  iterations: 200
  batch_size: 8
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  poly_power: 1.0
  augment: true
  crop: 128
  size: 48
  distributed: none
  processes: 2
evaluate:
  precision: float32
  timed_windows: 24
  bootstrap: 2000
  detector: ours
  velocity: buffer
  labels: evidence
  spin: launch
  launch: known
  fit: buffer
  calibrate: true
  decision: map
cpu:
  isa: avx2
  threads: 2
parallel:
  n_jobs: 2
  backend: loky
  address: null
