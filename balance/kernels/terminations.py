"""Episode terminations (reference §8, extended): failure conditions, time-out and the NaN guard."""

import warp as wp

from .. import task
from ..task import REASONS  # noqa: F401  (reason bit -> log name)
from .common import box_lowest_z, capsule_lowest_z, euler_xyz

# the reason bits of balance.task
TORSO_LOW = wp.constant(task.TORSO_LOW)
BOARD_GROUND = wp.constant(task.BOARD_GROUND)
FOOT_FAR = wp.constant(task.FOOT_FAR)
BOARD_YAW = wp.constant(task.BOARD_YAW)
BODY_GROUND = wp.constant(task.BODY_GROUND)
TIME_OUT = wp.constant(task.TIME_OUT)
NON_FINITE = wp.constant(task.NON_FINITE)


@wp.kernel
def compute_terminations(
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    episode_length: wp.array(dtype=int),  # steps taken in the episode, this one included
    max_episode_length: int,
    coords_per_world: int,
    dofs_per_world: int,
    bodies_per_world: int,
    torso: int,
    l_foot: int,
    board: int,
    ideal_in_board: wp.vec3,
    board_center: wp.vec3,  # board box centre in the board frame
    board_half: wp.vec3,
    shape_body: wp.array(dtype=int),  # robot collision shapes other than the feet: local body index
    shape_kind: wp.array(dtype=int),  # 0 box, 1 capsule
    shape_pos: wp.array(dtype=wp.vec3),  # centre in the body frame
    shape_size: wp.array(dtype=wp.vec3),  # box: half extents; capsule: (radius, half length, axis index)
    torso_min_z: float,  # [m]
    foot_max_dist: float,  # [m]
    board_max_yaw: float,  # [rad]
    ground_eps: float,  # [m] a shape lower than this touches the ground
    enable_time_out: int,
    reason: wp.array(dtype=int),  # out: bitmask of REASONS
    failed: wp.array(dtype=int),  # out: 1 where a failure condition holds (time-out and NaN excluded)
    done: wp.array(dtype=int),  # out: 1 where the episode ends (failure, time-out or NaN)
    time_out: wp.array(dtype=int),  # out: 1 where the episode is truncated (time-out or NaN, not a failure)
):
    w = wp.tid()
    r = int(0)
    finite = int(1)
    for i in range(coords_per_world):
        if not wp.isfinite(joint_q[w * coords_per_world + i]):
            finite = 0
    for i in range(dofs_per_world):
        if not wp.isfinite(joint_qd[w * dofs_per_world + i]):
            finite = 0
    b = w * bodies_per_world
    tf = body_q[b + torso]
    if finite == 0 or not wp.isfinite(tf[0]):
        r = NON_FINITE
    else:
        if tf[2] < torso_min_z:
            r = r | TORSO_LOW
        board_tf = body_q[b + board]
        if box_lowest_z(board_tf, board_center, board_half) < ground_eps:
            r = r | BOARD_GROUND
        lf = wp.transform_get_translation(body_q[b + l_foot])
        if wp.length(lf - wp.transform_point(board_tf, ideal_in_board)) > foot_max_dist:
            r = r | FOOT_FAR
        yaw = euler_xyz(wp.transform_get_rotation(board_tf))[2]
        if wp.abs(yaw) > board_max_yaw:
            r = r | BOARD_YAW
        for s in range(shape_body.shape[0]):
            stf = body_q[b + shape_body[s]]
            size = shape_size[s]
            z = float(0.0)
            if shape_kind[s] == 0:
                z = box_lowest_z(stf, shape_pos[s], size)
            else:
                z = capsule_lowest_z(stf, shape_pos[s], size[0], size[1], int(size[2]))
            if z < ground_eps:
                r = r | BODY_GROUND
        if enable_time_out != 0 and episode_length[w] >= max_episode_length:
            r = r | TIME_OUT
    fail = int(0)
    if (r & (TORSO_LOW | BOARD_GROUND | FOOT_FAR | BOARD_YAW | BODY_GROUND)) != 0:
        fail = 1
    trunc = int(0)
    if fail == 0 and (r & (TIME_OUT | NON_FINITE)) != 0:
        trunc = 1
    reason[w] = r
    failed[w] = fail
    time_out[w] = trunc
    done[w] = wp.max(fail, trunc)
