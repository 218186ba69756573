# @package _global_
# PL: Parallel mode + lower body (paper §II-C; Table V: 6 actions, 54 observations)
mode: PL
