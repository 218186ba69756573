# @package _global_
# PLS-RP: Parallel mode + lower body + shoulder roll and pitch joints (paper §II-C; Table V: 10 actions, 66 observations)
mode: PLS-RP
