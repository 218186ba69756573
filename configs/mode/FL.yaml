# @package _global_
# FL: Free mode + lower body (paper §II-C; Table V: 10 actions, 54 observations)
mode: FL
