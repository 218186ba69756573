"""The task's shared definitions, without warp or torch: the actor observation's layout (term names, sizes and
order of both variants), the deployable sensors' noise, the termination reason bits, the shapes of the "body on the
ground" termination and the reward terms.

The Warp kernels (:mod:`balance.kernels`) write their observations at these offsets and report these reason bits;
the Newton env (:mod:`balance.env`) sizes its buffers from here; the deployment runtime (:mod:`balance.deploy`) and
the second simulator (:mod:`balance.sim2sim`) build the same vectors from the same tables.

Every observation starts with three N-sized joint terms (N controlled joints, in the mode's canonical order):
``joint_pos``, ``joint_vel``, ``prev_target``. Then

* ``obs=paper`` (Table III, 3 N + 24): :data:`TAIL_TERMS`;
* ``obs=deployable`` (one reading of the robot's own sensors, 3 N + 6 [+ 2] [+ 1]): :data:`DEPLOYABLE_TERMS`, then
  :data:`BOARD_IMU_TERMS` with the board IMU and :data:`ROLLER_SENSOR_TERMS` with the roller range finder; with
  ``obs_history`` H > 1 the H - 1 readings before it follow, newest first, named ``<name>[t-k]``.
"""

from __future__ import annotations

from . import robot_spec as spec

#: the joint terms every observation starts with, N values each
JOINT_TERMS = ("joint_pos", "joint_vel", "prev_target")
#: (name, size) of every Table III term after the 3 N joint terms, in order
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
#: (name, size) of the deployable reading's terms after the 3 N joint terms (the board sensors are optional)
DEPLOYABLE_TERMS = (
    ("imu_ang_vel", 3),  # torso IMU gyro: angular velocity in the torso frame [rad/s]
    ("imu_gravity", 3),  # torso IMU gravity direction in the torso frame (unit; no yaw information)
)
BOARD_IMU_TERMS = (
    ("board_imu_angle", 1),  # board roll about the roller axis from an IMU on the board, wrapped [rad]
    ("board_imu_rate", 1),  # board angular velocity about its own x (roll) axis [rad/s]
)
ROLLER_SENSOR_TERMS = (
    ("roller_offset", 1),  # a range finder on the board: the roller's centre along the board's long (y) axis,
    # from the board's centre, board frame [m]
)
OBS = ("paper", "deployable")
#: the longest observation history of the deployable actor (obs_history)
MAX_OBS_HISTORY = 16
#: sensor noise std of the deployable observation (sensor_noise=true) per term; the previous targets are the
#: controller's own and carry none. Its values in this order are the kernel's ``noise`` vector (:data:`SENSOR_NOISE`)
SENSOR_NOISE_STD = {
    "joint_pos": 0.005,  # joint encoder position [rad]
    "joint_vel": 0.05,  # joint encoder velocity [rad/s]
    "imu_ang_vel": 0.02,  # gyro [rad/s]
    "imu_gravity": 0.01,  # gravity direction [-]
    "board_imu_angle": 0.005,  # board IMU angle [rad]
    "board_imu_rate": 0.02,  # board IMU rate [rad/s]
    "roller_offset": 0.005,  # roller range finder [m]
}
SENSOR_NOISE = tuple(SENSOR_NOISE_STD.values())
#: obs=paper with sensor_noise=true (a privileged actor that reads what a sensor measures as noisily as the robot
#: does): the Table III terms an on-board sensor reads -> that sensor. The roller position's noise is one draw
#: along the board's long axis (the range finder's direction); every other term stays exact.
PAPER_SENSORS = {
    "joint_pos": "joint_pos",
    "joint_vel": "joint_vel",
    "root_ang_vel": "imu_ang_vel",  # world frame: an isotropic noise is the gyro's in any frame
    "board_angle": "board_imu_angle",
    "roller_pos": "roller_offset",
}


def noise_vector(terms, obs: str = "deployable", std=None) -> tuple[float, ...]:
    """The std of each entry of one frame of ``terms`` ((name, size), ...) under sensor noise of ``std`` (sensor ->
    std, the env's ``sensor_noise_std``; a sensor it leaves out has :data:`SENSOR_NOISE_STD`'s): a deployable
    term is its sensor's, an ``obs=paper`` term its :data:`PAPER_SENSORS` sensor's, 0 for the rest."""
    stds = {**SENSOR_NOISE_STD, **(std or {})}
    out = []
    for name, size in terms:
        sensor = name if obs == "deployable" else PAPER_SENSORS.get(name)
        out += [float(stds.get(sensor, 0.0))] * size
    return tuple(out)


def tail_terms(obs: str = "paper", board_imu: bool = True, roller_sensor: bool = False) -> tuple:
    """(name, size) of the terms after the joint terms of one observation frame."""
    if obs not in OBS:
        raise ValueError(f"obs={obs!r} is not allowed; allowed: {', '.join(OBS)}")
    if obs == "paper":
        return TAIL_TERMS
    return DEPLOYABLE_TERMS + (BOARD_IMU_TERMS if board_imu else ()) + (ROLLER_SENSOR_TERMS if roller_sensor else ())


def frame_terms(n: int, obs: str = "paper", board_imu: bool = True, roller_sensor: bool = False) -> tuple:
    """(name, size) of every term of one frame for ``n`` controlled joints, in order."""
    return tuple((name, n) for name in JOINT_TERMS) + tail_terms(obs, board_imu, roller_sensor)


def tail_offsets(terms) -> dict[str, int]:
    """Offset of each of ``terms`` ((name, size), ...) from the end of the 3 N joint terms."""
    out, k = {}, 0
    for name, size in terms:
        out[name] = k
        k += size
    return out


def deployable_frame_size(n: int, board_imu: bool = True, roller_sensor: bool = False) -> int:
    """Size of one deployable reading: 3 n + 6, + 2 with the board IMU, + 1 with the roller range finder."""
    return sum(size for _, size in frame_terms(n, "deployable", board_imu, roller_sensor))


def policy_obs_size(
    n: int, obs: str = "paper", board_imu: bool = True, roller_sensor: bool = False, history: int = 1
) -> int:
    """Size of the actor observation: 3 n + 24 (Table III) or one deployable reading x ``history``."""
    if obs == "paper":
        return sum(size for _, size in frame_terms(n))
    return deployable_frame_size(n, board_imu, roller_sensor) * history


def layout(
    n: int, obs: str = "paper", board_imu: bool = True, roller_sensor: bool = False, history: int = 1
) -> dict[str, slice]:
    """Named slices of the actor observation for ``n`` controlled joints: one frame under the terms' names and
    (deployable, ``history`` > 1) the ``history - 1`` readings before it, newest first, as ``<name>[t-k]``;
    ``history`` is ignored with ``obs=paper``."""
    frame, k = {}, 0
    for name, size in frame_terms(n, obs, board_imu, roller_sensor):
        frame[name] = slice(k, k + size)
        k += size
    out = dict(frame)
    for age in range(1, history if obs != "paper" else 1):
        for name, sl in frame.items():
            out[f"{name}[t-{age}]"] = slice(sl.start + age * k, sl.stop + age * k)
    return out


def obs_layout(n: int) -> dict[str, slice]:
    """Named slices of the Table III observation for ``n`` controlled joints; 3 n + 24 in all."""
    return layout(n)


def deployable_layout(
    n: int, board_imu: bool = True, roller_sensor: bool = False, history: int = 1
) -> dict[str, slice]:
    """Named slices of the deployable actor observation (see :func:`layout`)."""
    return layout(n, "deployable", board_imu, roller_sensor, history)


# ---------------------------------------------------------------------------------------------------- episodes
#: termination reason bits (a step's reason is their bitwise or)
TORSO_LOW, BOARD_GROUND, FOOT_FAR, BOARD_YAW, BODY_GROUND, TIME_OUT, NON_FINITE = 1, 2, 4, 8, 16, 32, 64
#: the failure conditions (time-out and the non-finite guard end an episode without failing it)
FAILURES = TORSO_LOW | BOARD_GROUND | FOOT_FAR | BOARD_YAW | BODY_GROUND
#: reason bit -> log name
REASONS = {
    TORSO_LOW: "torso_low",
    BOARD_GROUND: "board_ground",
    FOOT_FAR: "foot_far",
    BOARD_YAW: "board_yaw",
    BODY_GROUND: "body_ground",
    TIME_OUT: "time_out",
    NON_FINITE: "non_finite",
}
#: names of the four reward terms, in the order the reward kernel writes them
REWARD_TERMS = ("board_level", "upright", "board_velocity", "foot")


def body_ground_shapes() -> list[tuple]:
    """The robot's collision shapes other than the feet, which end an episode when below the ground epsilon:
    (link name, 0 box or 1 capsule, centre in the link frame, box half extents or capsule (radius, half length of
    the cylinder part, axis index))."""
    out = []
    for lk in spec.LINKS:
        if lk.name in spec.FOOT_LINKS:
            continue
        for s in lk.shapes:
            if s.kind == "box":
                out.append((lk.name, 0, tuple(s.pos), tuple(0.5 * v for v in s.size)))
            else:
                out.append((lk.name, 1, tuple(s.pos), (s.size[0], 0.5 * s.size[1], "XYZ".index(s.axis))))
    return out
