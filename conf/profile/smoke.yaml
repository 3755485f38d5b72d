# @package _global_
# Seconds to minutes: what the end-to-end tests run.
grid:
  settings: [mass, friction]
camera:
  width: 128
  height: 128
generate:
  sims:
    train: 4
    val: 2
    test: 2
