# @package _global_
# FA: Free mode + all joints (paper §II-C; Table V: 23 actions, 93 observations)
mode: FA
