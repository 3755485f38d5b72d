# Hydra root config. DVC composes it into params.yaml (`dvc config hydra.enabled True`):
#   dvc exp run -S profile=paper      dvc exp run -S 'grid.settings=[friction]'
# The committed params.yaml is this composition with no overrides (tests/test_config.py).
defaults:
  - world: thesis
  - camera: top_down
  - _self_
  - profile: small

seed: 0

# Which parts of the ablation grid `dvc repro` builds.
grid:
  settings: [mass, friction, material, mass_friction]
  flows: [farneback, spynet]
  # The thesis's input ablation (Table 5.6), besides buffer_flow on every setting:
  # the flow-only input with each flow method ...
  ablation:
    settings: [friction]
    flows: [farneback, spynet]
    inputs: [flow]
  # ... and the buffer only, an input that does not depend on the flow method. (What the crop costs against
  # the full frame, `buffer_flow-fullframe`, is measured on val by experiments/choices.py.)
  variants:
    settings: [friction]
    flows: [farneback]
    inputs: [buffer]

# The frames a prediction sees (t+1 .. t+q) and how far ahead it is scored.
buffer:
  q: 3
  future: 20

generate:
  num_balls: 3
  fps: 30
  duration_s: 2.0
  max_speed: 2.5        # start velocities ~ U(-max_speed, max_speed) m/s in x and y
  initial_spin: zero    # zero (spheres slide, then roll) | rolling (omega = z x v / r)
  sims:
    train: 48
    val: 24             # 48 windows, 144 spheres: what every tuned constant is chosen on
    test: 40            # 240 windows, 720 spheres: scored once, for the report

flow:
  windows:              # buffer windows per simulation, drawn uniformly from the valid starts
    train: 4
    val: 2
    test: 6             # the bootstrap resamples whole simulations, so 6 windows of one count as one draw
  # The flow stage stores the flows of train and val, the splits later stages read (pipeline/scene.py FLOW_SPLITS;
  # the evaluate stage computes every flow from the raw test frames). Of those, the splits that also store backward
  # flows: only the thesis's backtracking reads them, for its proposals' scores.
  backward_splits: [val]
  farneback:            # OpenCV's standard parameters, on frames resized by `scale`
    scale: 0.5          # 256 -> 128 px: displacements halve into the pyramid's reach (1.0: the thesis)
    pyr_scale: 0.5
    levels: 3
    winsize: 15
    iterations: 3
    poly_n: 5
    poly_sigma: 1.2
    flags: 0
  spynet:
    weights: null       # a public checkpoint (path or URL, sniklaus format); null: train our own
    levels: 6           # the public checkpoints have 6 levels
    scale: 0.25         # frames are resized by this before SpyNet (256 -> 64 px; 1.0 on a GPU)
    train:
      max_sims: 0       # 0: every train simulation of grid.settings
      pairs_per_sim: 6  # consecutive-frame pairs per simulation, both directions
      crop: 48          # levels larger than this train on a random crop (pixels at SpyNet scale); 0: never
      iterations: [100, 100, 100, 100, 2400, 1200]  # per level, coarse to fine: only the 32 and 64 px levels
                        # learn (models/spynet/train.json); val mask EPE 0.52-0.84 px, 0.57-0.96 at 1600 x3, 1200 x3
                        # with a constant lr (experiments/choices.json)
      batch_size: 4
      lr: 0.0003
      schedule: cosine  # the lr within each level: constant | cosine (decays to 0 over the level's iterations)
      moving_weight: 10 # loss weight of sphere pixels against background pixels
      skip_unlearned: true  # levels coarser than the coarsest that learned are not run (their flow: zero):
                        # val mask EPE lower in every setting at 0.8x the time a pair (experiments/choices.json: spynet_levels)

# The label classifier (thesis section 4.4): ResNet18, SGD, polynomial decay.
train:
  epochs: 1
  iterations: 200       # per epoch
  batch_size: 8
  lr: 0.01              # the thesis's 0.1 diverges or collapses to one class from scratch here (README)
  momentum: 0.9
  weight_decay: 0.0001
  poly_power: 1.0
  augment: true         # each batch in a random one of the square's 8 symmetries (not in the thesis; README)
  crop: 128             # frame pixels around the proposal's q centres; 0: the full frame
  size: 48              # network input size (the crop is resized to it)
  distributed: none     # ddp: the stage runs itself under torchrun, `processes` ranks sharing each batch
  processes: 2          #   (DistributedDataParallel; gloo on CPUs, NCCL and a GPU per rank where there are GPUs)

# De-animating a test window (evaluate, report).
evaluate:
  precision: float32    # the CNN and SpyNet at test time; bfloat16 (faster, needs cpu.isa: native and AVX512-BF16 or AMX)
  timed_windows: 24     # test windows timed apart, on an otherwise idle machine (the scoring runs in parallel)
  bootstrap: 2000       # resamples of whole simulations for every 95% interval
  # Our estimator's parts (pipeline/deanimate.py PARTS), each switchable for an ablation: ours, or the thesis's
  # (the report's "What each part of ours buys", on val: experiments/choices.json "ablation").
  detector: ours        # our detector, tracked through every buffer frame; thesis: SimpleBlobDetector, flow backtracking
  velocity: buffer      # from the buffer centres and the world's frictions (pipeline/motion.py); flow: at the centre
  labels: evidence      # the CNN weighed by how each label explains motion, size and colour; cnn: the CNN's own
  spin: launch          # ours' spin at t+q: slid since the clip's first frame, launched without spin (as generate's
                        # initial_spin: zero), carried through a collision in the buffer; rolling: the thesis's
  launch: known         # the window's frames since the launch without spin, read by the spin and the labels' evidence;
                        # unknown: not (the thesis's; footage whose launch nobody saw: vda predict without --launch)
  fit: buffer           # radius, colour and a rolling sphere's centre at t+q from every buffer frame; last: t+q's alone
  calibrate: true       # ours: divide out what the renderer does to a sphere's radius and colour (pipeline/deanimate.py;
                        # on val: reconstruction MSE 0.0013-0.0014 -> 0.0003-0.0004, experiments/choices.json)
  decision: map         # the most likely labels' rollout (the thesis's); expected: of the likeliest assignments',
                        # the rollout of least expected position error (on val: the same errors, choices.json)

# The arithmetic of every stage (pipeline/cpu.py): which instruction set numpy, OpenCV, OpenBLAS, MKL and
# torch may use, and torch's threads. avx2: the same bits on any x86-64 CPU with AVX2; native: this CPU's.
cpu:
  isa: avx2
  threads: 2

# Where the per-simulation work runs (stages/common.py). Output is identical for any n_jobs and backend.
parallel:
  n_jobs: 2
  backend: loky         # joblib's loky | threading | multiprocessing, or dask
  address: null         # dask: a scheduler (tcp://host:8786), its workers started in this folder; null: a
                        # LocalCluster of n_jobs worker processes here
