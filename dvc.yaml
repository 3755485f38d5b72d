# The pipeline; each stage is a matrix over the grid that params.yaml gives.
# A stage lists exactly the params it reads, so a change reruns only what depends on it.
stages:
  generate:
    matrix:
      setting: ${grid.settings}
    cmd: python -m stages.generate --setting ${item.setting}
    deps:
      - stages/generate.py
      - pipeline/generate.py
      - pipeline/physics.py
      - pipeline/camera.py
      - pipeline/scene.py
      - pipeline/dataset.py
    params:
      - seed
      - world
      - camera
      - generate
    outs:
      - data/sims/${item.setting}
