# @package _global_
# Default: the whole grid on a 2-core laptop without a GPU, in minutes.
generate:
  sims:
    train: 100
    val: 20
    test: 40
