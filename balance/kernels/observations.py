"""Observations: paper Table III (3 N + 24 for N controlled joints) and the deployable on-board-sensor set."""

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


#: (name, size) of the deployable actor observation's terms after the 3 N joint terms (board sensors optional)
DEPLOYABLE_TERMS = (
    ("imu_ang_vel", 3),  # torso IMU gyro: angular velocity in the torso frame [rad/s]
    ("imu_gravity", 3),  # torso IMU gravity direction in the torso frame (unit; no yaw information)
)
BOARD_IMU_TERMS = (
    ("board_imu_angle", 1),  # board roll about the roller axis from an IMU on the board [rad]
    ("board_imu_rate", 1),  # board angular velocity about its own x (roll) axis [rad/s]
)
ROLLER_SENSOR_TERMS = (
    ("roller_offset", 1),  # a range finder on the board: the roller's centre along the board's long (y) axis,
                           # from the board's centre, board frame [m]
)


def deployable_frame_size(n: int, board_imu: bool = True, roller_sensor: bool = False) -> int:
    """Size of one deployable reading: 3 n + 6, + 2 with the board IMU, + 1 with the roller range finder."""
    return 3 * n + 6 + (2 if board_imu else 0) + (1 if roller_sensor else 0)


def deployable_layout(n: int, board_imu: bool = True, roller_sensor: bool = False,
                      history: int = 1) -> dict[str, slice]:
    """Named slices of the deployable actor observation for ``n`` controlled joints: the newest reading under the
    terms' names, then (``history`` > 1) the ``history - 1`` readings before it, newest first, as
    ``<name>[t-k]``."""
    terms = DEPLOYABLE_TERMS + (BOARD_IMU_TERMS if board_imu else ()) + (ROLLER_SENSOR_TERMS if roller_sensor else ())
    frame = _layout(n, terms)
    size = deployable_frame_size(n, board_imu, roller_sensor)
    out = dict(frame)
    for k in range(1, history):
        for name, sl in frame.items():
            out[f"{name}[t-{k}]"] = slice(sl.start + k * size, sl.stop + k * size)
    return out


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
    noise: wp.array(dtype=float),  # (7,) std: joint pos, joint vel, gyro, gravity, board angle, board rate,
                                   # roller offset (0: off)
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
    imu = 3 * n + 6  # first index after the torso IMU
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
        elif i < 3 * n + 3:
            v = gyro[i - 3 * n]
            s = noise[2]
        elif i < imu:
            v = grav[i - 3 * n - 3]
            s = noise[3]
        elif board_imu != 0 and i == imu:
            v = board_angle
            s = noise[4]
        elif board_imu != 0 and i == imu + 1:
            v = board_rate
            s = noise[5]
        elif roller_sensor != 0:
            v = roller_offset
            s = noise[6]
        if s > 0.0:
            v = v + s * wp.randn(state)
        cur = v
        if latency > 0 and reset[w] == 0 and (i < 2 * n or i >= 3 * n):
            cur = held[w, i]
        held[w, i] = v
        for j in range(history - 1):  # age the older readings by one step (the oldest drops out)
            k = history - 1 - j
            if reset[w] != 0:
                obs[w, k * frame + i] = cur
            else:
                obs[w, k * frame + i] = obs[w, (k - 1) * frame + i]
        obs[w, i] = cur
    rng[w] = state
