# @package _global_
# PA: Parallel mode + all joints (paper §II-C; Table V: 19 actions, 93 observations)
mode: PA
