# @package _global_
# Default: the whole grid on a 2-core laptop without a GPU, in minutes (conf/config.yaml's sizes).
