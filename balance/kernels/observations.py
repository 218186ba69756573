"""Observations (paper Table III; obs = 3 N + 24 for N controlled joints)."""

import warp as wp

from .common import euler_xyz

#: (name, size) of every observation term after the 3 N joint terms, in order
TAIL_TERMS = (
    ("root_ang_vel", 3),  # torso angular velocity, world frame [rad/s]
    ("root_euler", 3),  # torso roll, pitch, yaw, each wrapped to (-pi, pi] [rad]
    ("root_pos", 3),  # torso position, world frame [m]
    ("l_foot_rel", 3),  # left foot origin - torso origin, world frame [m]
    ("r_foot_rel", 3),  # right foot origin - torso origin, world frame [m]
    ("l_foot_dist", 1),  # distance of the left foot to its ideal spot on the board [m]
    ("up_proj", 1),  # z component of the torso's up axis (1 = upright)
    ("board_pos", 3),  # board origin (centre of its top face) [m]
    ("board_angle", 1),  # board roll about the roller axis, wrapped [rad]
    ("roller_pos", 3),  # roller centre [m]
)


def _layout(n: int, tail) -> dict[str, slice]:
    """Named slices: the 3 n joint terms, then ``tail`` ((name, size), ...)."""
    out = {"joint_pos": slice(0, n), "joint_vel": slice(n, 2 * n), "prev_target": slice(2 * n, 3 * n)}
    k = 3 * n
    for name, size in tail:
        out[name] = slice(k, k + size)
        k += size
    return out


def obs_layout(n: int) -> dict[str, slice]:
    """Named slices of the observation vector (Table III) for ``n`` controlled joints; 3 n + 24 in all."""
    return _layout(n, TAIL_TERMS)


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
        obs[w, k + c] = ang[c]
        obs[w, k + 3 + c] = e[c]
        obs[w, k + 6 + c] = p[c]
        obs[w, k + 9 + c] = lf[c] - p[c]
        obs[w, k + 12 + c] = rf[c] - p[c]
    obs[w, k + 15] = d
    obs[w, k + 16] = up[2]
    for c in range(3):
        obs[w, k + 17 + c] = bp[c]
    obs[w, k + 20] = be[0]
    for c in range(3):
        obs[w, k + 21 + c] = rp[c]


#: (name, size) of the deployable actor observation's terms after the 3 N joint terms (board IMU terms optional)
DEPLOYABLE_TERMS = (
    ("imu_ang_vel", 3),  # torso IMU gyro: angular velocity in the torso frame [rad/s]
    ("imu_gravity", 3),  # torso IMU gravity direction in the torso frame (unit; no yaw information)
)
BOARD_IMU_TERMS = (
    ("board_imu_angle", 1),  # board roll about the roller axis from an IMU on the board [rad]
    ("board_imu_rate", 1),  # board angular velocity about its own x (roll) axis [rad/s]
)


def deployable_layout(n: int, board_imu: bool = True) -> dict[str, slice]:
    """Named slices of the deployable actor observation for ``n`` controlled joints."""
    return _layout(n, DEPLOYABLE_TERMS + (BOARD_IMU_TERMS if board_imu else ()))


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
    board_imu: int,  # 1: append the board IMU terms
    noise: wp.array(dtype=float),  # (6,) std: joint pos, joint vel, gyro, gravity, board angle, board rate (0: off)
    rng: wp.array(dtype=wp.uint32),
    latency: int,  # 0: current readings; 1: the readings of the previous control step
    reset: wp.array(dtype=int),  # worlds just reset: no reading from the previous episode leaks in
    held: wp.array2d(dtype=float),  # (worlds, dim) in/out: the previous step's readings
    obs: wp.array2d(dtype=float),  # (worlds, dim) out: the actor observation
):
    """What the real robot's sensors give: joint encoders (positions, velocities) of the controlled joints, its own
    previous joint targets, the torso IMU (gyro and gravity direction in the torso frame) and, optionally, an IMU
    on the board (roll angle and roll rate). Gaussian sensor noise and one step of latency are options."""
    w = wp.tid()
    n = ctrl_coord.shape[0]
    dim = obs.shape[1]
    state = rng[w]
    b = w * bodies_per_world
    q = wp.transform_get_rotation(body_q[b + torso])
    gyro = wp.quat_rotate_inv(q, wp.spatial_bottom(body_qd[b + torso]))
    grav = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    bq = wp.transform_get_rotation(body_q[b + board])
    board_rate = wp.quat_rotate_inv(bq, wp.spatial_bottom(body_qd[b + board]))[0]
    board_angle = euler_xyz(bq)[0]
    for i in range(dim):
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
        elif i < 3 * n + 3:
            v = gyro[i - 3 * n]
            s = noise[2]
        elif i < 3 * n + 6:
            v = grav[i - 3 * n - 3]
            s = noise[3]
        elif i == 3 * n + 6:
            v = board_angle
            s = noise[4]
        else:
            v = board_rate
            s = noise[5]
        if s > 0.0:
            v = v + s * wp.randn(state)
        if latency > 0 and reset[w] == 0:
            obs[w, i] = held[w, i]
        else:
            obs[w, i] = v
        held[w, i] = v
    rng[w] = state
