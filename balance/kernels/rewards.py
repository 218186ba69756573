"""Reward (paper eq. 2-6, and the reference code's sum, reference §7)."""

import warp as wp

from .. import task
from .common import euler_xyz

PAPER = wp.constant(0)
REFERENCE = wp.constant(1)
NON_FINITE = wp.constant(task.NON_FINITE)
#: names of the four logged terms, in the order of the ``terms`` output
TERMS = task.REWARD_TERMS


@wp.kernel
def compute_rewards(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    failed: wp.array(dtype=int),
    reason: wp.array(dtype=int),
    bodies_per_world: int,
    torso: int,
    l_foot: int,
    board: int,
    ideal_in_board: wp.vec3,
    variant: int,  # PAPER or REFERENCE
    board_weight: float,  # 20 in eq. 3
    foot_weight: float,  # 20 in eq. 6
    foot_penalty: float,  # k of the -k D added to the foot term (not in the paper; 0: off)
    failure_reward: float,  # replaces the reward of a failure step (-1)
    reward: wp.array(dtype=float),  # out
    terms: wp.array2d(dtype=float),  # out (worlds, 4): TERMS (balance.task.REWARD_TERMS)
):
    """paper:     r = (1 - 20 theta^2) - (1 - proj) - |omega_board| + (1 - 20 D^2)          (eq. 2-6)
    reference: r = (1 - 20 theta^2) - (1 - proj) - |v_board|     + D                  (the code behind Table VI)
    theta: board roll wrapped to (-pi, pi]; proj: torso up-axis z component clipped to [0, 1];
    omega_board / v_board: board angular / linear velocity; D: left foot distance to its ideal spot. Either
    variant's foot term (the last) gets - foot_penalty * D (0 by default: as above)."""
    w = wp.tid()
    b = w * bodies_per_world
    board_tf = body_q[b + board]
    theta = euler_xyz(wp.transform_get_rotation(board_tf))[0]
    up = wp.quat_rotate(wp.transform_get_rotation(body_q[b + torso]), wp.vec3(0.0, 0.0, 1.0))
    proj = wp.clamp(up[2], 0.0, 1.0)
    qd = body_qd[b + board]
    lf = wp.transform_get_translation(body_q[b + l_foot])
    d = wp.length(lf - wp.transform_point(board_tf, ideal_in_board))
    t0 = 1.0 - board_weight * theta * theta
    t1 = -(1.0 - proj)
    t2 = float(0.0)
    t3 = float(0.0)
    if variant == REFERENCE:
        t2 = -wp.length(wp.spatial_top(qd))
        t3 = d
    else:
        t2 = -wp.length(wp.spatial_bottom(qd))
        t3 = 1.0 - foot_weight * d * d
    t3 = t3 - foot_penalty * d
    r = t0 + t1 + t2 + t3
    if failed[w] != 0:
        r = failure_reward
    if (reason[w] & NON_FINITE) != 0:  # non-finite state: no reward, no signal from garbage
        r = 0.0
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        t3 = 0.0
    reward[w] = r
    terms[w, 0] = t0
    terms[w, 1] = t1
    terms[w, 2] = t2
    terms[w, 3] = t3
