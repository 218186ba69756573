"""Robinion2, the board and the roller: the one source of truth for every number of the scene.

Everything the USD generator (:mod:`balance.assets`), the scene builder (:mod:`balance.scene`) and the
environment read about the robot lives here. The numbers are the facts of the authors' robot description
(joint origins, axes, limits, efforts, link masses and inertias, see ``shared/docs/reference_implementation.md``
§3-§4), written out by hand, with these deliberate changes:

* the two copy-paste mass errors of the original description are fixed with the mirror link's values
  (``r_hip_yaw_link`` takes ``l_hip_yaw_link``'s, ``l_hip_pitch_link`` takes ``r_hip_pitch_link``'s mirrored),
  so the robot weighs 7.64 kg (paper: 7.5 kg) instead of 8.41 kg;
* every link that can touch something has a collision primitive, the legs between hip and foot included
  (capsules along thigh and shank); the primitives are boxes and capsules sized from the robot's meshes;
* the board is a 730 x 280 x 37 mm, 2.3 kg solid box (Table I) and the roller a true solid cylinder,
  113 mm x 430 mm, 1.5 kg, whose inertia is that of a cylinder about its own axis.

Frames: link frames follow the robot description (x forward, y left, z up at the zero pose). The robot stands
facing world +x; the board's long axis runs along world y (the robot's left-right) and the roller axis along
world x, so the board rocks about x, in the robot's frontal plane.

Units: metres, kilograms, radians, seconds, newton-metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PI_2 = math.pi / 2
HIP_SPLAY = 0.266  # [rad] built-in roll of the hip (and opposite at the ankle): 15.24 deg


@dataclass(frozen=True)
class Shape:
    """A collision primitive in its link's frame. ``kind`` is ``box`` (``size`` = full edge lengths) or
    ``capsule`` (``size`` = (radius, full length of the cylinder part), axis along the link's local ``axis``)."""

    kind: str
    pos: tuple[float, float, float]
    size: tuple[float, ...]
    axis: str = "Z"


@dataclass(frozen=True)
class Link:
    name: str
    mass: float  # [kg]
    com: tuple[float, float, float]  # [m] in the link frame
    inertia: tuple[float, float, float, float, float, float]  # [kg m^2] ixx, iyy, izz, ixy, ixz, iyz about the COM
    shapes: tuple[Shape, ...] = ()

    def inertia_matrix(self) -> np.ndarray:
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=np.float64)


@dataclass(frozen=True)
class Joint:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]  # [m] origin of the child frame in the parent frame
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [rad] fixed-axis roll, pitch, yaw of that origin
    axis: tuple[float, float, float] | None = None  # unit axis in the child frame; None: a fixed joint
    lower: float = 0.0  # [rad]
    upper: float = 0.0  # [rad]
    effort: float = 0.0  # [N m]
    velocity: float = 0.0  # [rad/s]

    @property
    def fixed(self) -> bool:
        return self.axis is None


def _box(pos, size):
    return Shape("box", tuple(pos), tuple(size))


def _capsule(pos, radius, length, axis="Z"):
    return Shape("capsule", tuple(pos), (radius, length), axis)


def _mirror_y(v):
    return (v[0], -v[1], v[2])


def _mirror_inertia(i):
    ixx, iyy, izz, ixy, ixz, iyz = i
    return (ixx, iyy, izz, -ixy, ixz, -iyz)


# --------------------------------------------------------------------------------------------- joints
X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
NX, NY, NZ = (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)
_ARM_LIM = 2.8274
_PITCH = math.pi / 4

# the robot's tables, one joint or link a row (not reformatted)
# fmt: off
JOINTS: tuple[Joint, ...] = (
    Joint("torso_pitch_joint", "torso_link", "upper_body_link", (0.019, 0.0245, 0.07075), axis=Y,
          lower=-0.52, upper=1.5708, effort=10.6, velocity=3.14),
    Joint("head_yaw_joint", "upper_body_link", "head_yaw_link", (-0.0125, -0.0245, 0.183051), axis=Z,
          lower=-1.5708, upper=1.5708, effort=4.1, velocity=4.82),
    Joint("head_pitch_joint", "head_yaw_link", "head_pitch_link", (0.0, 0.019, 0.047), axis=NY,
          lower=-1.5708, upper=1.5708, effort=4.1, velocity=4.82),
    Joint("l_shoulder_pitch_joint", "upper_body_link", "l_shoulder_link", (-0.02089, 0.0815, 0.1388), axis=Y,
          lower=-_ARM_LIM, upper=_ARM_LIM, effort=10.6, velocity=3.14),
    Joint("l_shoulder_roll_joint", "l_shoulder_link", "l_arm_1_link", (0.0245, 0.030017, -0.022), axis=NX,
          lower=-1.5708, upper=1.5708, effort=10.6, velocity=3.14),
    Joint("l_elbow_pitch_joint", "l_arm_1_link", "l_arm_2_link", (-0.0245, 0.118, 0.0), axis=Y,
          lower=-_ARM_LIM, upper=_ARM_LIM, effort=4.1, velocity=4.82),
    Joint("l_elbow_yaw_joint", "l_arm_2_link", "l_arm_3_link", (0.022, 0.060, 0.0245), axis=NZ,
          lower=-1.5708, upper=1.5708, effort=10.6, velocity=3.14),
    Joint("l_gripper_fixed_joint", "l_arm_3_link", "l_gripper", (0.0, 0.068, -0.0245)),
    Joint("r_shoulder_pitch_joint", "upper_body_link", "r_shoulder_link", (-0.02089, -0.1305, 0.1388), axis=NY,
          lower=-_ARM_LIM, upper=_ARM_LIM, effort=10.6, velocity=3.14),
    Joint("r_shoulder_roll_joint", "r_shoulder_link", "r_arm_1_link", (0.0245, -0.030017, -0.022), axis=NX,
          lower=-1.5708, upper=1.5708, effort=10.6, velocity=3.14),
    Joint("r_elbow_pitch_joint", "r_arm_1_link", "r_arm_2_link", (-0.0245, -0.118, 0.0), axis=NY,
          lower=-_ARM_LIM, upper=_ARM_LIM, effort=4.1, velocity=4.82),
    Joint("r_elbow_yaw_joint", "r_arm_2_link", "r_arm_3_link", (0.022, -0.060, 0.0245), axis=NZ,
          lower=-1.5708, upper=1.5708, effort=10.6, velocity=3.14),
    Joint("r_gripper_fixed_joint", "r_arm_3_link", "r_gripper", (0.0, -0.068, -0.0245)),
    # left leg
    Joint("l_hip_yaw_joint", "torso_link", "l_hip_yaw_link", (0.0, 0.055, -0.006), axis=NZ,
          lower=-_ARM_LIM, upper=_ARM_LIM, effort=10.6, velocity=3.14),
    Joint("l_hip_roll_joint", "l_hip_yaw_link", "l_hip_roll_pitch_link", (-0.042125, 0.0, -0.050),
          rpy=(HIP_SPLAY, 0.0, 0.0), axis=NX, lower=-0.7854, upper=0.7854, effort=9.9, velocity=4.08),
    Joint("l_hip_pitch_joint", "l_hip_roll_pitch_link", "l_hip_pitch_link", (0.06575, 0.0245, 0.0), axis=NY,
          lower=0.0, upper=_PITCH, effort=9.9, velocity=4.08),
    Joint("l_knee_pitch_joint", "l_hip_pitch_link", "l_knee_pitch_link", (0.0, 0.0, -0.190), axis=NY,
          lower=-PI_2, upper=0.0, effort=9.9, velocity=4.08),
    Joint("l_ankle_pitch_joint", "l_knee_pitch_link", "l_ankle_pitch_link", (0.0, 0.0, -0.190), axis=NY,
          lower=0.0, upper=_PITCH, effort=9.9, velocity=4.08),
    Joint("l_ankle_roll_joint", "l_ankle_pitch_link", "l_foot_link", (-0.06575, -0.0245, 0.0),
          rpy=(-HIP_SPLAY, 0.0, 0.0), axis=NX, lower=-1.5708, upper=1.5708, effort=9.9, velocity=4.08),
    # right leg
    Joint("r_hip_yaw_joint", "torso_link", "r_hip_yaw_link", (0.0, -0.055, -0.006), axis=NZ,
          lower=-_ARM_LIM, upper=_ARM_LIM, effort=10.6, velocity=3.14),
    Joint("r_hip_roll_joint", "r_hip_yaw_link", "r_hip_roll_pitch_link", (-0.042125, 0.0, -0.050),
          rpy=(-HIP_SPLAY, 0.0, 0.0), axis=NX, lower=-0.7854, upper=0.7854, effort=9.9, velocity=4.08),
    Joint("r_hip_pitch_joint", "r_hip_roll_pitch_link", "r_hip_pitch_link", (0.06575, -0.0245, 0.0), axis=NY,
          lower=0.0, upper=_PITCH, effort=9.9, velocity=4.08),
    Joint("r_knee_pitch_joint", "r_hip_pitch_link", "r_knee_pitch_link", (0.0, 0.0, -0.190), axis=NY,
          lower=-PI_2, upper=0.0, effort=9.9, velocity=4.08),
    Joint("r_ankle_pitch_joint", "r_knee_pitch_link", "r_ankle_pitch_link", (0.0, 0.0, -0.190), axis=NY,
          lower=0.0, upper=_PITCH, effort=9.9, velocity=4.08),
    Joint("r_ankle_roll_joint", "r_ankle_pitch_link", "r_foot_link", (-0.06575, 0.0245, 0.0),
          rpy=(HIP_SPLAY, 0.0, 0.0), axis=NX, lower=-1.5708, upper=1.5708, effort=9.9, velocity=4.08),
)

REVOLUTE_JOINTS: tuple[Joint, ...] = tuple(j for j in JOINTS if not j.fixed)
#: The canonical joint order of this project (observations, actions, PD targets): depth-first in the robot
#: description's declaration order, i.e. torso/head, left arm, right arm, left leg, right leg.
JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in REVOLUTE_JOINTS)
assert len(JOINT_NAMES) == 23

# ---------------------------------------------------------------------------------------------- links
_HIP_YAW = dict(mass=0.048671, com=(0.002613, 0.0, -0.016031), inertia=(2.0e-5, 8.9e-5, 8.0e-5, 0, 0, 0))
_THIGH_R = dict(mass=0.125336, com=(0.005543, -0.0245, -0.098751), inertia=(3.39e-4, 3.00e-4, 8.4e-5, 0, 0, 0))
_SHANK_I = (8.05e-4, 7.52e-4, 1.20e-4, 0, 0, 0)
_HRP_I = (1.98e-4, 4.06e-4, 3.26e-4, 0, 0, 0)
_FOOT_I = (2.90e-4, 6.63e-4, 8.99e-4, 0, 0, 0)

# collision primitives, per side (s = +1 left, -1 right); leg links lie on their roll plane at y = -s*0.0245
_LEG_R = 0.028  # [m] capsule radius of thigh and shank
_LEG_LEN = 0.190 - 2 * _LEG_R - 0.012  # cylinder part, leaves a gap at the knee and ankle


def _arm_links(s: float, p: str) -> list[Link]:
    return [
        Link(f"{p}_shoulder_link", 0.044923, (0.0, s * 0.010235, -0.004313), (1.3e-5, 2.7e-5, 2.5e-5, 0, 0, 0),
             (_box((0.0, s * 0.010, -0.004), (0.056, 0.068, 0.071)),)),
        Link(f"{p}_arm_1_link", 0.389041, (-0.02789, s * 0.046707, 0.0), (6.98e-4, 1.17e-4, 7.53e-4, -s * 7.9e-5, 0, 0),
             (_box((-0.0245, s * 0.059, 0.0), (0.075, 0.100, 0.035)),)),
        Link(f"{p}_arm_2_link", 0.051730, (0.003756, s * 0.032656, 0.0), (3.6e-5, 2.8e-5, 2.5e-5, 0, 0, 0),
             (_box((0.004, s * 0.033, 0.0), (0.069, 0.060, 0.055)),)),
        Link(f"{p}_arm_3_link", 0.246669, (0.0, s * 0.018081, -0.023869), (1.35e-4, 6.4e-5, 1.21e-4, 0, 0, 0),
             (_box((0.0, s * 0.020, -0.024), (0.041, 0.050, 0.054)),)),
        Link(f"{p}_gripper", 0.216195, (s * 0.000002, s * 0.043774, 0.003217), (1.83e-4, 1.04e-4, 1.91e-4, 0, 0, 0),
             (_box((0.0, s * 0.044, 0.003), (0.063, 0.090, 0.063)),)),
    ]


def _leg_links(s: float, p: str) -> list[Link]:
    thigh_com = _THIGH_R["com"] if s < 0 else _mirror_y(_THIGH_R["com"])
    return [
        Link(f"{p}_hip_yaw_link", _HIP_YAW["mass"], _HIP_YAW["com"], _HIP_YAW["inertia"],
             (_box((0.0, 0.0, -0.016), (0.096, 0.035, 0.063)),)),
        Link(f"{p}_hip_roll_pitch_link", 0.467377,
             (0.045037, 0.000333, -0.015045) if s > 0 else (-0.020713, -0.024167, 0.015045), _HRP_I,
             (_box((0.045, 0.0, 0.0), (0.102, 0.060, 0.065)),)),
        Link(f"{p}_hip_pitch_link", _THIGH_R["mass"], thigh_com, _THIGH_R["inertia"],
             (_capsule((0.0, -s * 0.0245, -0.095), _LEG_R, _LEG_LEN),)),
        Link(f"{p}_knee_pitch_link", 0.334780, (0.00042, -0.024035 if s > 0 else -0.024965, -0.040918), _SHANK_I,
             (_capsule((0.0, -s * 0.0245, -0.095), _LEG_R, _LEG_LEN),)),
        Link(f"{p}_ankle_pitch_link", 0.467377, (-0.020713, -s * 0.024167, 0.015045), _HRP_I, ()),
        # foot: x in [-0.05, 0.14], sole at z = -0.053 (the board top / ground contact plane)
        Link(f"{p}_foot_link", 0.241931, (0.045052, s * 0.01162, -0.047578), _FOOT_I,
             (_box((0.045, 0.0, -0.020), (0.190, 0.116, 0.066)),)),
    ]


LINKS: tuple[Link, ...] = tuple(
    [
        Link("torso_link", 0.960747, (-0.007122, 0.000256, 0.034914), (0.002662, 0.001197, 0.002578, 0, 1.13e-4, 0),
             (_box((-0.007, 0.0, 0.020), (0.114, 0.152, 0.0935)),)),
        Link("upper_body_link", 1.234139, (-0.029870, -0.024411, 0.123492),
             (0.006795, 0.003101, 0.006100, 0, -9.8e-5, 0),
             (_box((-0.030, -0.0245, 0.110), (0.113, 0.214, 0.2005)),)),
        Link("head_yaw_link", 0.017180, (0.0, 0.0, 0.015679), (9e-6, 5e-6, 6e-6, 0, 0, 0), ()),
        Link("head_pitch_link", 0.164500, (0.000985, -0.018216, 0.022305), (1.15e-4, 9.2e-5, 4.7e-5, 0, 0, 0),
             (_box((0.0, -0.019, 0.022), (0.037, 0.102, 0.079)),)),
    ]
    + _arm_links(1.0, "l") + _arm_links(-1.0, "r") + _leg_links(1.0, "l") + _leg_links(-1.0, "r")
)
# fmt: on

LINK_NAMES: tuple[str, ...] = tuple(link.name for link in LINKS)
ROOT_LINK = "torso_link"
FOOT_LINKS = ("l_foot_link", "r_foot_link")
SOLE_Z = -0.053  # [m] the sole plane in the foot frame


def link(name: str) -> Link:
    for lk in LINKS:
        if lk.name == name:
            return lk
    raise KeyError(f"unknown link {name!r}; links are: {', '.join(LINK_NAMES)}")


def joint(name: str) -> Joint:
    for j in JOINTS:
        if j.name == name:
            return j
    raise KeyError(f"unknown joint {name!r}; joints are: {', '.join(j.name for j in JOINTS)}")


ROBOT_MASS = sum(lk.mass for lk in LINKS)  # [kg] 7.64

# ------------------------------------------------------------------------------------- board and roller


@dataclass(frozen=True)
class Board:
    """Table I: 730 x 280 x 37 mm, 2.3 kg. Frame origin at the centre of the top face, long axis = y."""

    length: float = 0.730  # [m] along its y
    width: float = 0.280  # [m] along its x
    thickness: float = 0.037  # [m]
    mass: float = 2.3  # [kg]

    @property
    def half_extents(self) -> tuple[float, float, float]:
        return (self.width / 2, self.length / 2, self.thickness / 2)

    @property
    def com(self) -> tuple[float, float, float]:
        return (0.0, 0.0, -self.thickness / 2)

    @property
    def inertia(self) -> tuple[float, float, float]:
        """Solid box about its centre, [kg m^2]."""
        a, b, c = self.width, self.length, self.thickness
        m = self.mass / 12.0
        return (m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b))


@dataclass(frozen=True)
class Roller:
    """Table I: 113 mm diameter x 430 mm, 1.5 kg; a solid cylinder whose axis is its frame's x axis."""

    radius: float = 0.0565  # [m]
    length: float = 0.430  # [m]
    mass: float = 1.5  # [kg]

    @property
    def inertia(self) -> tuple[float, float, float]:
        """Solid cylinder about its centre with the symmetry axis along x, [kg m^2]."""
        r, h, m = self.radius, self.length, self.mass
        axial = 0.5 * m * r * r
        transverse = m * (3 * r * r + h * h) / 12.0
        return (axial, transverse, transverse)


BOARD = Board()
ROLLER = Roller()

#: Where the right foot is welded to the board (board_attach=right_foot): the board frame in the right foot
#: frame. The board's centre sits 0.155 m to the robot's left of the right foot, at sole height, centred on the
#: foot's length (reference §3.2, ``r_leg_base_fixed_joint``).
BOARD_IN_RIGHT_FOOT = (0.045, 0.155, SOLE_Z)
#: The ideal spot of the left foot's frame origin in the board frame: the mirror image of the right foot.
IDEAL_LEFT_FOOT_IN_BOARD = (-0.045, 0.155, -SOLE_Z)
RIGHT_FOOT_IN_BOARD = (-0.045, -0.155, -SOLE_Z)


# ------------------------------------------------------------------------------------------- kinematics
def quat_from_rpy(r: float, p: float, y: float) -> np.ndarray:
    """Fixed-axis roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r)) as a quaternion (x, y, z, w)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(r / 2),
        math.sin(r / 2),
        math.cos(p / 2),
        math.sin(p / 2),
        math.cos(y / 2),
        math.sin(y / 2),
    )
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def rot_from_quat(q) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_axis_angle(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def forward_kinematics(q: dict[str, float] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Link frames (R, p) relative to the torso frame for joint angles ``q`` (missing joints = 0)."""
    q = q or {}
    frames = {ROOT_LINK: (np.eye(3), np.zeros(3))}
    for j in JOINTS:  # declaration order is parent-before-child
        rp, pp = frames[j.parent]
        r = rp @ rot_from_quat(quat_from_rpy(*j.rpy))
        p = pp + rp @ np.asarray(j.xyz)
        if not j.fixed:
            r = r @ rot_axis_angle(j.axis, q.get(j.name, 0.0))
        frames[j.child] = (r, p)
    return frames


def standing_height() -> float:
    """Height of the torso frame above the soles at the zero pose [m] (0.4756)."""
    _, p = forward_kinematics()["l_foot_link"]
    return float(-(p[2] + SOLE_Z))


def scene_layout(clearance: float) -> dict[str, tuple[float, float, float]]:
    """World positions of roller, board and robot at the start of an episode (robot facing +x, identity
    orientations): the roller rests on the ground, the board lies level on it with its centre over the roller
    axis, the robot stands on the board with its right foot at the weld spot. ``clearance`` [m] (the scene's
    ``SceneConfig.clearance``) separates the stacked bodies so they start just out of contact."""
    roller_z = ROLLER.radius
    board_top = 2 * ROLLER.radius + BOARD.thickness + clearance
    frames = forward_kinematics()
    _, p_rfoot = frames["r_foot_link"]
    # board origin = right foot origin + BOARD_IN_RIGHT_FOOT (the foot is level at the zero pose)
    torso = np.array([0.0, 0.0, board_top]) - (p_rfoot + np.asarray(BOARD_IN_RIGHT_FOOT))
    return {"roller": (0.0, 0.0, roller_z), "board": (0.0, 0.0, board_top), "robot": tuple(float(v) for v in torso)}


@dataclass(frozen=True)
class Gains:
    """PD gains per joint (reference §3.4): joints a mode controls, and joints it holds at a fixed target."""

    kp_controlled: float = 80.0  # [N m / rad]
    kd_controlled: float = 1.0  # [N m s / rad]
    kp_held: float = 5000.0
    kd_held: float = 100.0


GAINS = Gains()
FRICTION = 1.0  # static = dynamic friction of every contact (Table IV)
