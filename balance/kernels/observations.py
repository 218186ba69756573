"""Observations: paper Table III (3 N + 24 for N controlled joints) and the deployable on-board-sensor set, written
at the offsets of the layout in :mod:`balance.task`."""

import warp as wp

from ..task import (  # noqa: F401
    BOARD_IMU_TERMS,
    DEPLOYABLE_TERMS,
    ROLLER_SENSOR_TERMS,
    TAIL_TERMS,
    deployable_frame_size,
    deployable_layout,
    obs_layout,
    tail_offsets,
)
from .common import euler_xyz

#: offsets of the Table III terms after the 3 N joint terms, and of the deployable reading's sensors
_PAPER = tail_offsets(TAIL_TERMS)
ROOT_ANG_VEL = wp.constant(_PAPER["root_ang_vel"])
ROOT_EULER = wp.constant(_PAPER["root_euler"])
ROOT_POS = wp.constant(_PAPER["root_pos"])
L_FOOT_REL = wp.constant(_PAPER["l_foot_rel"])
R_FOOT_REL = wp.constant(_PAPER["r_foot_rel"])
L_FOOT_DIST = wp.constant(_PAPER["l_foot_dist"])
UP_PROJ = wp.constant(_PAPER["up_proj"])
BOARD_POS = wp.constant(_PAPER["board_pos"])
BOARD_ANGLE = wp.constant(_PAPER["board_angle"])
ROLLER_POS = wp.constant(_PAPER["roller_pos"])
_IMU = tail_offsets(DEPLOYABLE_TERMS)
IMU_ANG_VEL = wp.constant(_IMU["imu_ang_vel"])
IMU_GRAVITY = wp.constant(_IMU["imu_gravity"])
TORSO_IMU_SIZE = wp.constant(sum(size for _, size in DEPLOYABLE_TERMS))
_BOARD_IMU = tail_offsets(BOARD_IMU_TERMS)  # from the end of the torso IMU
BOARD_IMU_ANGLE = wp.constant(_BOARD_IMU["board_imu_angle"])
BOARD_IMU_RATE = wp.constant(_BOARD_IMU["board_imu_rate"])


@wp.func
def ideal_left_foot(board_tf: wp.transform, ideal_in_board: wp.vec3):
    return wp.transform_point(board_tf, ideal_in_board)


@wp.kernel
def compute_observations(
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    prev_target: wp.array2d(dtype=float),  # (worlds, N)
    ctrl_coord: wp.array(dtype=int),  # (N,) local joint_q index of each controlled joint
    ctrl_dof: wp.array(dtype=int),  # (N,) local joint_qd index
    coords_per_world: int,
    dofs_per_world: int,
    bodies_per_world: int,
    torso: int,
    l_foot: int,
    r_foot: int,
    board: int,
    roller: int,
    ideal_in_board: wp.vec3,
    obs: wp.array2d(dtype=float),  # (worlds, 3 N + 24)
):
    w = wp.tid()
    n = ctrl_coord.shape[0]
    for i in range(n):
        obs[w, i] = joint_q[w * coords_per_world + ctrl_coord[i]]
        obs[w, n + i] = joint_qd[w * dofs_per_world + ctrl_dof[i]]
        obs[w, 2 * n + i] = prev_target[w, i]
    b = w * bodies_per_world
    tf = body_q[b + torso]
    p = wp.transform_get_translation(tf)
    q = wp.transform_get_rotation(tf)
    ang = wp.spatial_bottom(body_qd[b + torso])
    e = euler_xyz(q)
    lf = wp.transform_get_translation(body_q[b + l_foot])
    rf = wp.transform_get_translation(body_q[b + r_foot])
    board_tf = body_q[b + board]
    d = wp.length(lf - ideal_left_foot(board_tf, ideal_in_board))
    up = wp.quat_rotate(q, wp.vec3(0.0, 0.0, 1.0))
    bp = wp.transform_get_translation(board_tf)
    be = euler_xyz(wp.transform_get_rotation(board_tf))
    rp = wp.transform_get_translation(body_q[b + roller])
    k = 3 * n
    for c in range(3):
        obs[w, k + ROOT_ANG_VEL + c] = ang[c]
        obs[w, k + ROOT_EULER + c] = e[c]
        obs[w, k + ROOT_POS + c] = p[c]
        obs[w, k + L_FOOT_REL + c] = lf[c] - p[c]
        obs[w, k + R_FOOT_REL + c] = rf[c] - p[c]
    obs[w, k + L_FOOT_DIST] = d
    obs[w, k + UP_PROJ] = up[2]
    for c in range(3):
        obs[w, k + BOARD_POS + c] = bp[c]
    obs[w, k + BOARD_ANGLE] = be[0]
    for c in range(3):
        obs[w, k + ROLLER_POS + c] = rp[c]


@wp.func
def one_step_late(held: wp.array2d(dtype=float), reset: wp.array(dtype=int), w: int, i: int, v: float, current: bool):
    """Entry ``i`` of world ``w`` one control step late: the value ``held`` from the step before (``v`` is held
    for the next), but ``current`` entries (the controller's own previous targets; every entry without latency)
    and every entry of a world just reset (no reading from the previous episode leaks in) are the current ``v``."""
    late = held[w, i]
    held[w, i] = v
    if current or reset[w] != 0:
        return v
    return late


@wp.kernel
def compute_deployable_observations(
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    prev_target: wp.array2d(dtype=float),  # (worlds, N)
    ctrl_coord: wp.array(dtype=int),
    ctrl_dof: wp.array(dtype=int),
    coords_per_world: int,
    dofs_per_world: int,
    bodies_per_world: int,
    torso: int,
    board: int,
    roller: int,
    board_imu: int,  # 1: the board IMU terms
    roller_sensor: int,  # 1: the roller range finder term
    noise: wp.array(dtype=float),  # (7,) std (balance.task.SENSOR_NOISE's order): joint pos, joint vel, gyro,
    # gravity, board angle, board rate, roller offset (0: off)
    rng: wp.array(dtype=wp.uint32),
    latency: int,  # 0: current readings; 1: the sensors' readings of the previous control step (the robot's own
    # previous targets are never late: the controller holds them)
    reset: wp.array(dtype=int),  # worlds just reset: no reading from the previous episode leaks in
    held: wp.array2d(dtype=float),  # (worlds, frame) in/out: the previous step's readings
    obs: wp.array2d(dtype=float),  # (worlds, frame * history) in/out: the actor observation, newest reading first
):
    """What the real robot's sensors give: joint encoders (positions, velocities) of the controlled joints, its own
    previous joint targets, the torso IMU (gyro and gravity direction in the torso frame) and, optionally, an IMU
    on the board (roll angle and roll rate) and a range finder on the board (where the roller is along it).
    Gaussian sensor noise, one step of sensor latency (the previous targets stay current: they are the
    controller's own, not a sensor's) and a history of the last ``obs.shape[1] / frame`` readings are options; in a
    world just reset every history slot holds the current reading."""
    w = wp.tid()
    n = ctrl_coord.shape[0]
    frame = held.shape[1]
    history = obs.shape[1] // frame
    state = rng[w]
    b = w * bodies_per_world
    q = wp.transform_get_rotation(body_q[b + torso])
    gyro = wp.quat_rotate_inv(q, wp.spatial_bottom(body_qd[b + torso]))
    grav = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    board_tf = body_q[b + board]
    bq = wp.transform_get_rotation(board_tf)
    board_rate = wp.quat_rotate_inv(bq, wp.spatial_bottom(body_qd[b + board]))[0]
    board_angle = euler_xyz(bq)[0]
    rel = wp.transform_get_translation(body_q[b + roller]) - wp.transform_get_translation(board_tf)
    roller_offset = wp.quat_rotate_inv(bq, rel)[1]
    imu = 3 * n + TORSO_IMU_SIZE  # first index after the torso IMU
    for i in range(frame):
        v = float(0.0)
        s = float(0.0)
        if i < n:
            v = joint_q[w * coords_per_world + ctrl_coord[i]]
            s = noise[0]
        elif i < 2 * n:
            v = joint_qd[w * dofs_per_world + ctrl_dof[i - n]]
            s = noise[1]
        elif i < 3 * n:
            v = prev_target[w, i - 2 * n]
        elif i < imu:
            r = i - 3 * n
            if r >= IMU_GRAVITY and r < IMU_GRAVITY + 3:
                v = grav[r - IMU_GRAVITY]
                s = noise[3]
            else:
                v = gyro[r - IMU_ANG_VEL]
                s = noise[2]
        elif board_imu != 0 and i == imu + BOARD_IMU_ANGLE:
            v = board_angle
            s = noise[4]
        elif board_imu != 0 and i == imu + BOARD_IMU_RATE:
            v = board_rate
            s = noise[5]
        elif roller_sensor != 0:
            v = roller_offset
            s = noise[6]
        if s > 0.0:
            v = v + s * wp.randn(state)
        cur = one_step_late(held, reset, w, i, v, latency == 0 or (i >= 2 * n and i < 3 * n))
        for j in range(history - 1):  # age the older readings by one step (the oldest drops out)
            k = history - 1 - j
            if reset[w] != 0:
                obs[w, k * frame + i] = cur
            else:
                obs[w, k * frame + i] = obs[w, (k - 1) * frame + i]
        obs[w, i] = cur
    rng[w] = state


@wp.kernel
def paper_actor_observations(
    obs: wp.array2d(dtype=float),  # (worlds, size) the current Table III state
    body_q: wp.array(dtype=wp.transform),
    bodies_per_world: int,
    board: int,
    noise: wp.array(dtype=float),  # (size,) std of each entry (balance.task.noise_vector; all 0: exact)
    roller_begin: int,  # the roller position's 3 entries: one draw of their std along the board's long axis
    rng: wp.array(dtype=wp.uint32),
    latency: int,  # 0: the current state; 1: the state of the control step before
    reset: wp.array(dtype=int),  # worlds just reset: no reading from the previous episode leaks in
    targets_begin: int,  # [targets_begin, targets_end): the previous targets' entries, never late
    targets_end: int,
    held: wp.array2d(dtype=float),  # (worlds, size) in/out: the previous step's (noisy) observation
    actor: wp.array2d(dtype=float),  # (worlds, size) out: the actor's observation
):
    """The privileged actor's view of the Table III state (``obs=paper`` with ``env.sensor_noise=true`` and/or
    ``env.obs_latency=1``; the critic reads the exact, current state): Gaussian noise on the terms an on-board
    sensor reads (:data:`balance.task.PAPER_SENSORS`; the roller position's along the board's long axis, the
    direction the range finder measures), then one step of latency on every entry but the previous targets (the
    controller's own); in a world just reset, the current reading."""
    w = wp.tid()
    state = rng[w]
    roller = wp.vec3(0.0, 0.0, 0.0)  # the range finder's noise, along the board's long axis (none: no rotation)
    if noise[roller_begin] > 0.0:
        axis = wp.quat_rotate(wp.transform_get_rotation(body_q[w * bodies_per_world + board]), wp.vec3(0.0, 1.0, 0.0))
        roller = noise[roller_begin] * wp.randn(state) * axis
    for i in range(obs.shape[1]):
        v = obs[w, i]
        if i >= roller_begin and i < roller_begin + 3:
            v = v + roller[i - roller_begin]
        elif noise[i] > 0.0:
            v = v + noise[i] * wp.randn(state)
        current = latency == 0 or (i >= targets_begin and i < targets_end)
        actor[w, i] = one_step_late(held, reset, w, i, v, current)
    rng[w] = state
