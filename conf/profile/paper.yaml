# @package _global_
# The thesis's sizes (sections 4.1, 4.4): 1000/200/200 simulations per setting, full
# 256x256 frames into the CNN, 5 epochs x 1000 iterations, Farnebäck and SpyNet at full
# resolution. A GPU box.
generate:
  sims:
    train: 1000
    val: 200
    test: 200
flow:
  windows:
    train: 4
    val: 2
    test: 4
  farneback:
    scale: 1.0
  spynet:
    scale: 1.0
    train:
      crop: 0
      iterations: [1000, 1000, 1000, 2000, 2000, 4000]
train:
  epochs: 5
  iterations: 1000
  crop: 0
  size: 256
