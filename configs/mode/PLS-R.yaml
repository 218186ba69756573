# @package _global_
# PLS-R: Parallel mode + lower body + shoulder roll joints (paper §II-C; Table V: 8 actions, 60 observations)
mode: PLS-R
