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

generate:
  num_balls: 3
  fps: 30
  duration_s: 2.0
  max_speed: 2.5        # start velocities ~ U(-max_speed, max_speed) m/s in x and y
  initial_spin: zero    # zero (spheres slide, then roll) | rolling (omega = z x v / r)
  sims:
    train: 100
    val: 20
    test: 40

# Local workers (joblib). Output is identical for any n_jobs.
parallel:
  n_jobs: 2
  backend: loky
