# @package _global_
# Seconds to minutes: what the end-to-end tests run (every stage, tiny sizes).
grid:
  settings: [mass, friction]
  ablation:
    flows: [farneback]
camera:
  width: 128
  height: 128
generate:
  sims:
    train: 4
    val: 2
    test: 2
flow:
  windows:
    train: 2
    val: 1
    test: 1
  spynet:
    scale: 0.5
    train:
      pairs_per_sim: 2
      crop: 32
      iterations: [2, 2, 2, 2, 2, 4]
train:
  epochs: 1
  iterations: 10
  crop: 64
  size: 32
