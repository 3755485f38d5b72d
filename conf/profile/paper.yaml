# @package _global_
# The thesis's sizes (section 4.1): 1000/200/200 simulations per setting, 256x256.
generate:
  sims:
    train: 1000
    val: 200
    test: 200
